"""The RLlib seam (``algorithms.rllib_compat``): the pinned RLlib version, every private name the seam
lists still exists in that shape, no Drover module uses any other RLlib private name, and every method
Drover overrides in an RLlib subclass is marked ``@override``. An RLlib upgrade that moves or renames
what Drover relies on fails here, by name."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
import textwrap
from functools import cache
from pathlib import Path

import pytest
import ray

import algorithms
from algorithms import rllib_compat
from algorithms.rllib_compat import (
    INTERNAL_NAMES,
    PRIVATE_ATTRIBUTES,
    PRIVATE_HOOKS,
    PRIVATE_METHODS,
    RLLIB_VERSION,
    EnvRunnerInternals,
    IMPALALearnerInternals,
    MeanStdFilterInternals,
)

ROOT = Path(__file__).resolve().parents[2]
PRIVATE = re.compile(r"^_[A-Za-z0-9]\w*$")  # one leading underscore, not a dunder


def _drover_modules() -> list[str]:
    names = [m.name for m in pkgutil.walk_packages(algorithms.__path__, "algorithms.")]
    return [n for n in names if n != "algorithms.rllib_compat"]


def _is_rllib(cls: type) -> bool:
    return cls.__module__.startswith("ray.")


def _drover_rllib_subclasses() -> list[type]:
    """Every class defined in ``algorithms`` (outside the seam) with an RLlib class among its bases."""
    out = []
    for name in _drover_modules():
        module = importlib.import_module(name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == name and any(_is_rllib(base) for base in cls.__mro__[1:]):
                out.append(cls)
    return out


@cache
def _private_names_in(cls: type) -> frozenset[str]:
    """The ``self._name`` identifiers RLlib's source of ``cls`` uses (attributes and methods alike)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return frozenset()
    return frozenset(re.findall(r"self\.(_[A-Za-z0-9]\w*)", source)) | frozenset(
        re.findall(r"def (_[A-Za-z0-9]\w*)\(", source)
    )


@cache
def _rllib_private_names() -> frozenset[str]:
    """Private attribute and method names RLlib defines anywhere (``self._x =`` or ``def _x``)."""
    names: set[str] = set()
    for path in Path(ray.rllib.__file__).parent.rglob("*.py"):
        text = path.read_text(errors="ignore")
        names.update(re.findall(r"self\.(_[A-Za-z0-9]\w*)\s*(?::[^=\n]*)?=[^=]", text))
        names.update(re.findall(r"def (_[A-Za-z0-9]\w*)\(", text))
    return frozenset(names)


def _parameters(fn) -> list[str]:
    """Parameter names, without the ``_ray_trace_ctx`` Ray adds to the methods of classes made actors."""
    return [p for p in inspect.signature(fn).parameters if p != "_ray_trace_ctx"]


def _hooks_of(cls: type) -> set[str]:
    return {name for (owner, name) in PRIVATE_HOOKS if issubclass(cls, owner)}


def _class_ast(cls: type) -> ast.ClassDef:
    node = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0]
    assert isinstance(node, ast.ClassDef)
    return node


def test_rllib_is_the_pinned_version():
    assert ray.__version__.startswith(RLLIB_VERSION + "."), (ray.__version__, RLLIB_VERSION)
    (pin,) = re.findall(r'"ray\[[^\]]*\]([^"]*)"', (ROOT / "pyproject.toml").read_text())
    assert pin == f"=={RLLIB_VERSION}.*", pin


@pytest.mark.parametrize(("owner", "name"), list(PRIVATE_HOOKS), ids=lambda x: getattr(x, "__name__", x))
def test_each_private_hook_exists_with_its_signature(owner, name):
    expected = PRIVATE_HOOKS[(owner, name)]
    attr = inspect.getattr_static(owner, name)  # AttributeError: RLlib renamed or removed the hook
    if expected is None:
        assert isinstance(attr, property), f"{owner.__name__}.{name} is no longer a property"
    else:
        assert _parameters(getattr(owner, name)) == list(expected)


@pytest.mark.parametrize(("owner", "name"), list(PRIVATE_METHODS), ids=lambda x: getattr(x, "__name__", x))
def test_each_private_method_exists_with_its_signature(owner, name):
    assert _parameters(getattr(owner, name)) == list(PRIVATE_METHODS[(owner, name)])


@pytest.mark.parametrize("owner", list(PRIVATE_ATTRIBUTES), ids=lambda c: c.__name__)
def test_each_private_attribute_is_still_assigned_by_rllib(owner):
    sources = "\n".join(inspect.getsource(c) for c in owner.__mro__ if _is_rllib(c))
    for name in PRIVATE_ATTRIBUTES[owner]:
        assert re.search(rf"self\.{name}\s*(:[^=]*)?=[^=]", sources), f"{owner.__name__} no longer assigns {name}"


@pytest.mark.parametrize("module", list(INTERNAL_NAMES), ids=lambda m: m.__name__)
def test_each_internal_module_name_exists(module):
    for name in INTERNAL_NAMES[module]:
        assert hasattr(module, name), f"{module.__name__}.{name}"


def test_make_time_major_keeps_its_signature():
    assert list(inspect.signature(rllib_compat.make_time_major).parameters)[:3] == [
        "tensor",
        "trajectory_len",
        "recurrent_seq_len",
    ]


@pytest.mark.parametrize(
    ("mixin", "rllib_cls"),
    [
        (EnvRunnerInternals, rllib_compat.SingleAgentEnvRunner),
        (IMPALALearnerInternals, rllib_compat.IMPALALearner),
        (MeanStdFilterInternals, rllib_compat.MeanStdFilter),
    ],
)
def test_seam_mixins_do_not_shadow_rllib_names(mixin, rllib_cls):
    """A name the mixin adds must not be one RLlib's class already has (or assigns on its instances)."""
    added = {n for n in vars(mixin) if not n.startswith("_")}
    sources = "\n".join(inspect.getsource(c) for c in rllib_cls.__mro__ if _is_rllib(c))
    for name in added:
        assert not hasattr(rllib_cls, name), f"{rllib_cls.__name__}.{name} exists: the mixin would shadow it"
        assert not re.search(rf"self\.{name}\b", sources), f"{rllib_cls.__name__} uses self.{name}"


def test_no_drover_class_uses_a_private_rllib_name_outside_the_seam():
    """``self._x`` in a Drover subclass of an RLlib class, where ``_x`` is a name RLlib's own classes of
    that hierarchy use, is allowed only as a registered hook (``PRIVATE_HOOKS``) that the class overrides."""
    classes = _drover_rllib_subclasses()
    assert len(classes) >= 8, [c.__name__ for c in classes]
    problems = []
    for cls in classes:
        rllib_names = set().union(*(_private_names_in(c) for c in cls.__mro__ if _is_rllib(c)))
        hooks = _hooks_of(cls)
        for node in ast.walk(_class_ast(cls)):
            if isinstance(node, ast.Attribute) and PRIVATE.match(node.attr):
                name = node.attr
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and PRIVATE.match(node.name):
                name = node.name
            else:
                continue
            if name in rllib_names and name not in hooks:
                problems.append(f"{cls.__module__}.{cls.__name__}: {name}")
    assert not problems, "RLlib private names used outside algorithms.rllib_compat: " + ", ".join(sorted(problems))


def test_no_drover_module_reaches_into_rllib_objects():
    """``obj._x`` (``obj`` not ``self``) where ``_x`` is a private name RLlib defines and Drover does not:
    only the seam may do that."""
    rllib_names = _rllib_private_names()
    drover_defined: set[str] = set()
    trees = {}
    for path in [*(ROOT / "algorithms").rglob("*.py"), *(ROOT / "app").rglob("*.py")]:
        if path.name == "rllib_compat.py":
            continue
        tree = ast.parse(path.read_text())
        trees[path] = tree
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and PRIVATE.match(node.name):
                drover_defined.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                drover_defined.add(node.attr)
    problems = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and PRIVATE.match(node.attr)):
                continue
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if node.attr in rllib_names and node.attr not in drover_defined:
                problems.append(f"{path.relative_to(ROOT)}:{node.lineno}: .{node.attr}")
    assert not problems, "use algorithms.rllib_compat instead: " + ", ".join(problems)


def test_every_override_in_an_rllib_subclass_is_marked():
    """Each method a Drover class defines that an RLlib base class also has carries ``@override(Base)``."""
    unmarked = []
    for cls in _drover_rllib_subclasses():
        bases = [c for c in cls.__mro__[1:] if _is_rllib(c)]
        for node in _class_ast(cls).body:
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) or node.name.startswith("__"):
                continue
            if not any(hasattr(base, node.name) for base in bases):
                continue
            marked = any(
                isinstance(d, ast.Call) and isinstance(d.func, ast.Name) and d.func.id == "override"
                for d in node.decorator_list
            )
            if not marked:
                unmarked.append(f"{cls.__name__}.{node.name}")
    assert not unmarked, "overrides without @override(Parent): " + ", ".join(unmarked)


def test_dropped_batches_fold_into_the_aggregation_count_without_skipping_it():
    """IMPALA's thread aggregates when its counter, after +1, equals the interval: drops are folded only
    up to one short of it, the rest carried to the next update."""
    from algorithms.rllib_compat import fold_dropped

    assert fold_dropped(0, 0, 4) == (0, 0)
    assert fold_dropped(0, 2, 4) == (2, 0)  # the next update's +1 makes 3
    assert fold_dropped(1, 5, 4) == (3, 3)  # +1 → 4: aggregate; 3 left for later
    assert fold_dropped(0, 7, 1) == (0, 7)  # interval 1: every update aggregates anyway
    # any number of drops between updates: every interval's aggregation still happens
    counter, pending, aggregations = 0, 0, 0
    for drops in [3, 0, 9, 1, 0, 0, 5]:
        pending += drops
        counter, pending = fold_dropped(counter, pending, 4)
        counter += 1  # IMPALA's own +1 for the update
        if counter == 4:
            counter, aggregations = 0, aggregations + 1
    assert aggregations >= 4
