"""The docs: generated tables up to date with their sources, a short README, no broken relative links."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md"))]


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


report = _load("bench_report", ROOT / "bench" / "report.py")


# --- (a) generated regions ------------------------------------------------------------------------
def test_generated_regions_are_up_to_date():
    assert report.check() == [], "run `python bench/report.py` and commit docs/"


@pytest.mark.parametrize(("file", "region"), sorted(report.REGIONS))
def test_a_hand_edited_table_is_reported(tmp_path, file, region):
    docs = tmp_path / "docs"
    shutil.copytree(DOCS, docs)
    shutil.copy(README, tmp_path / README.name)
    path = report.region_file(docs, file)
    lines = path.read_text().splitlines(keepends=True)
    start = lines.index(f"<!-- {region}:start -->\n")
    separator = next(i for i in range(start, len(lines)) if re.fullmatch(r"\|[-:| ]+\|\n", lines[i]))
    assert separator + 1 < lines.index(f"<!-- {region}:end -->\n")
    lines[separator + 1] = lines[separator + 1].replace("| ", "| edited by hand ", 1)  # the first data row
    edited = "".join(lines)
    path.write_text(edited)
    problems = report.check(docs)
    assert problems == [f"{path.relative_to(tmp_path)}: region {region!r} is out of date (python bench/report.py)"]
    assert subprocess.run([sys.executable, report.__file__, "--check", "--docs", str(docs)]).returncode == 1
    assert path.read_text() == edited  # --check writes nothing
    assert report.regenerate(docs) == [path]
    assert report.check(docs) == []


def test_missing_and_unknown_regions_are_reported(tmp_path):
    docs = tmp_path / "docs"
    shutil.copytree(DOCS, docs)
    shutil.copy(README, tmp_path / README.name)
    path = docs / "benchmarks.md"
    path.write_text(path.read_text().replace("<!-- learning:", "<!-- lerning:"))
    problems = report.check(docs)
    assert "docs/benchmarks.md: region 'learning' is missing" in problems
    assert "docs/benchmarks.md: unknown region 'lerning'" in problems


def test_report_imports_only_the_standard_library():
    code = (
        "import importlib.util, sys\n"
        "before = set(sys.modules)\n"
        f"spec = importlib.util.spec_from_file_location('report', {str(report.__file__)!r})\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "assert m.check() == []\n"
        "assert 'algorithms.vtrace_ppo.vtrace_ppo' not in sys.modules, 'RLlib algorithm imported'\n"
        "import json; print(json.dumps(sorted({n.split('.')[0] for n in set(sys.modules) - before})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    imported = set(json.loads(out))
    assert imported - set(sys.stdlib_module_names) == {"algorithms"}
    assert not imported & {"ray", "torch", "numpy", "gymnasium", "app"}


def test_throughput_table_is_the_one_bench_throughput_prints():
    throughput = _load("bench_throughput", ROOT / "bench" / "throughput.py")
    results = json.loads((ROOT / "bench" / "results" / "throughput.json").read_text())["results"]
    assert report.throughput_table().startswith(throughput.markdown_table(results) + "\n")


# --- (b) README -----------------------------------------------------------------------------------
def test_readme_is_short_and_has_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 120
    assert "make train" in text
    assert "make test" in text


# --- (c) links ------------------------------------------------------------------------------------
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
CODE = re.compile(r"`[^`\n]*`")


def _links(page: Path) -> list[str]:
    text = CODE.sub("", FENCE.sub("", page.read_text()))
    return [t for t in LINK.findall(text) if not re.match(r"^[a-z][a-z0-9+.-]*:", t)]  # not http:, mailto:


def _anchors(page: Path) -> set[str]:
    """GitHub's heading ids: lower case, punctuation dropped, spaces to hyphens."""
    headings = re.findall(r"^#+\s+(.+?)\s*$", FENCE.sub("", page.read_text()), re.MULTILINE)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_relative_links_point_to_existing_files(page):
    assert page.exists()
    broken = []
    for target in _links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(target)
    assert broken == [], f"{page.relative_to(ROOT)}: broken links {broken}"


def test_the_docs_pages_exist_and_are_linked_from_the_readme():
    linked = {(README.parent / t.partition("#")[0]).resolve() for t in _links(README)}
    for name in ("architecture", "algorithm", "scaling", "environments", "benchmarks"):
        assert (DOCS / f"{name}.md").resolve() in linked
