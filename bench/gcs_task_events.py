"""GCS memory against the number of tasks run, at Ray's default task-event cap and at Drover's (not a test).

Ray's GCS keeps the events of the last ``task_events_max_num_task_in_gcs`` tasks (100,000 by default)
for the dashboard; every sample request, weight broadcast and metrics call of a training run is a task,
so a long run's GCS grows until the cap. This runs ``--tasks`` trivial tasks in batches of 5,000 on a
fresh local Ray (``app.local_ray.start_local_ray``) per setting and records the ``gcs_server`` RSS after
each batch. Writes ``bench/results/gcs_task_events.json``.

    python bench/gcs_task_events.py [--tasks 60000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results" / "gcs_task_events.json"
BATCH = 5000

PROBE = """
import json, sys, time
import psutil, ray
from app.local_ray import start_local_ray
cap, tasks = int(sys.argv[1]), int(sys.argv[2])
start_local_ray(2, log_to_driver=False, _system_config={"task_events_max_num_task_in_gcs": cap})
@ray.remote
def f(x):
    return x
gcs = next(p for p in psutil.Process().children(recursive=True) if p.name() == "gcs_server")
rows = []
for done in range({batch}, tasks + 1, {batch}):
    ray.get([f.remote(i) for i in range({batch})])
    time.sleep(2)  # events are flushed to the GCS every second
    rows.append([done, round(gcs.memory_info().rss / 2**20, 1)])
ray.shutdown()
print(json.dumps(rows))
""".replace("{batch}", str(BATCH))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", type=int, default=60_000)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    from app.local_ray import TASK_EVENTS_KEPT

    results = {}
    for label, cap in (("ray default (100,000)", 100_000), (f"drover ({TASK_EVENTS_KEPT:,})", TASK_EVENTS_KEPT)):
        done = subprocess.run(
            [sys.executable, "-c", PROBE, str(cap), str(args.tasks)], cwd=ROOT, capture_output=True, text=True
        )
        if done.returncode != 0:
            raise SystemExit(done.stderr[-2000:])
        results[label] = json.loads(done.stdout.strip().splitlines()[-1])
        print(label, results[label], flush=True)
    args.out.write_text(json.dumps({"batch": BATCH, "tasks": args.tasks, "gcs_rss_mb": results}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
