"""Cold start of the viewer: ``symfactor view model.npz`` to its first frame, in fresh processes.

The model is ``bench/bench_viewer.py``'s (240 generated heads, 100 + 100 modes), built once into a
temporary folder. Each run starts ``python -m symfactor_core view MODEL --exit-after-first-frame``
and reads the epoch stamps it prints: seconds from the launch to the start-up window, to the main
window and to the first frame with the model drawn (issue 15's target: 2 s). Under Xvfb software
rendering (it starts xvfb-run itself when there is no DISPLAY). Before each run a fixed Python
loop is timed (:func:`cpu_reference`), since the machine's own speed varies by up to 2x.

Compiled bytecode: an installed package has its ``.pyc`` files (pip compiles them; an editable
install writes them on the first import), but this project's machines set
``PYTHONDONTWRITEBYTECODE=1``, so every start there compiled the viewer's own 49 modules from
source (0.15-0.3 s). By default the runs therefore get a bytecode cache of their own
(``PYTHONPYCACHEPREFIX``, a temporary folder, filled by one unmeasured launch), as a user's
second start has; ``--no-bytecode`` measures without one, as this environment is set.

    python3 bench/bench_cold_start.py [--runs 5] [--no-bytecode]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def one_run(model: Path, env: dict[str, str]) -> tuple[float, float, float]:
    """(start-up window, main window, first frame) seconds after the launch."""
    t = time.time()
    r = subprocess.run([sys.executable, "-m", "symfactor_core", "view", str(model), "--exit-after-first-frame"],
                       capture_output=True, text=True, timeout=180, env=env)
    if r.returncode != 0 or "first frame" not in r.stdout:
        raise SystemExit(f"viewer failed (exit {r.returncode}):\n{r.stdout}\n{r.stderr}")

    def stamp(label: str) -> float:
        return float(r.stdout.split(label)[1].split("(at ")[1].split(")")[0]) - t

    return stamp("start-up window shown after"), stamp("\nwindow shown after"), stamp("first frame after")


def cpu_reference() -> float:
    """Seconds for a fixed pure-Python loop (``sum(range(2e7))``) in a fresh process.

    The shared machine's CPU speed moves by up to 2x from minute to minute with no load of its
    own (the host's other guests): 0.31-0.35 s in its fast minutes, 0.5-0.6 s in its slow ones.
    Printed beside every run so that a reader can tell the two apart.
    """
    r = subprocess.run([sys.executable, "-c", "import time; t = time.perf_counter(); sum(range(20_000_000)); "
                        "print(time.perf_counter() - t)"], capture_output=True, text=True, timeout=60)
    return float(r.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--no-bytecode", action="store_true",
                    help="no bytecode cache: every start compiles the project's modules (PYTHONDONTWRITEBYTECODE=1)")
    args = ap.parse_args()
    if not os.environ.get("DISPLAY") and shutil.which("xvfb-run"):
        return subprocess.call(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, *sys.argv])
    from bench_viewer import build_model_file

    print(f"command: python3 bench/bench_cold_start.py --runs {args.runs}{' --no-bytecode' if args.no_bytecode else ''}")
    print(f"uptime: load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        model = build_model_file(Path(tmp) / "model.npz")
        env = dict(os.environ)
        if args.no_bytecode:
            env["PYTHONDONTWRITEBYTECODE"] = "1"
            env.pop("PYTHONPYCACHEPREFIX", None)
            print("bytecode: none written (PYTHONDONTWRITEBYTECODE=1; .pyc files already beside the "
                  "sources are still read, so on a clean checkout every start compiles the project's modules)")
        else:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
            one_run(model, env)                          # writes the cache; not measured
            print("bytecode: cached (one unmeasured start wrote it, as a user's first start does)")
        rows, refs = [], []
        for _ in range(args.runs):
            refs.append(cpu_reference())
            rows.append(one_run(model, env))
    for (w, m, f), ref in zip(rows, refs):
        print(f"start-up window {w:.2f} s, main window {m:.2f} s, first frame {f:.2f} s "
              f"(CPU reference loop before it: {ref:.3f} s)")
    print(f"first frame: median {statistics.median(r[2] for r in rows):.2f} s, "
          f"range {min(r[2] for r in rows):.2f}-{max(r[2] for r in rows):.2f} s (target 2 s); "
          f"load average after {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
