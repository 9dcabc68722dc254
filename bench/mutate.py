"""Mutation testing (mutmut, pinned in requirements-dev.lock) of PhyGile's core modules (``make mutate``).

Each group of modules is mutated against **only its own test files**, in its own copy of the repository
under ``--out/<group>`` (mutmut keeps its ``mutants/`` folder and state beside the config it reads), so the
working tree is never touched and groups don't interfere. mutmut generates every mutant of the group; a
fixed-seed random sample of ``--sample`` of them (default 150; 0 = all) is then run, which keeps the whole
run within an hour on 2 cores (every mutant of every group would take several). Per group it writes
``survivors.txt`` (the surviving mutants as diffs, ``mutmut show``) and merges the counts into
``--out/scores.json``; at the end it prints a markdown table for ``docs/testing.md``.

    python bench/mutate.py                      # every group, 150 sampled mutants each
    python bench/mutate.py --only gmt.mdp asfo  # some groups
    python bench/mutate.py --sample 0           # every mutant (hours)
    python bench/mutate.py --list

Score = killed / (killed + survived + no tests) over the mutants run; timeouts count as killed (the mutant hung
the tests), "suspicious" / "skipped" are listed apart. ``PHYGILE_MUTATION=1`` is set for the tests:
hypothesis then skips shrinking (a failing example is a kill, its minimal form is not needed); the tests run
single-threaded (``OMP_NUM_THREADS=1``).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

#: group name → (globs of the files to mutate, the group's own test files)
GROUPS: dict[str, tuple[list[str], list[str]]] = {
    "gmt.mdp": (["phygile/gmt/mdp/*"], ["tests/test_gmt_mdp.py", "tests/test_mutants.py"]),
    "core.rotations": (["phygile/core/rotations.py"],
                       ["tests/test_properties.py", "tests/test_gmt_mdp.py", "tests/test_mutants.py"]),
    "features": (["phygile/features/*"],
                 ["tests/test_features.py", "tests/test_mirror_asfo.py", "tests/test_mutants.py",
                  "tests/test_properties.py"]),
    "data.ingest": (["phygile/data/ingest.py", "phygile/data/formats.py"],
                    ["tests/test_ingest.py", "tests/test_hardening_ingest.py", "tests/test_ingest_mutants.py",
                     "tests/test_mutants.py", "tests/test_properties.py"]),
    "asfo": (["phygile/asfo/*"], ["tests/test_mirror_asfo.py", "tests/test_properties.py",
                                  "tests/test_label_tags_stages.py"]),
    "eval.metrics": (["phygile/eval/metrics.py"], ["tests/test_eval_metrics.py"]),
    "gen.tpmoe_schedule": (["phygile/gen/tpmoe.py", "phygile/gen/schedule.py"], ["tests/test_gen_model.py"]),
}

#: copied into every group's folder (relative to the repository root)
COPY = ["phygile", "tests", "pyproject.toml", "params.yaml"]
STATUSES = ("killed", "survived", "no tests", "timeout", "suspicious", "skipped", "segfault", "not checked")


def _copy_tree(dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", ".pytest_cache", ".hypothesis", "mutants")
    for name in COPY:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore)
        elif src.is_file():
            shutil.copy2(src, dst / name)


def _setup_cfg(globs: list[str], tests: list[str]) -> str:
    lines = ["[mutmut]", "source_paths = phygile", "only_mutate ="]
    lines += [f"    {g}" for g in globs]
    lines += ["pytest_add_cli_args_test_selection ="] + [f"    {t}" for t in tests]
    lines += ["pytest_add_cli_args =", "    -p", "    no:cacheprovider", "also_copy =", "    params.yaml"]
    # CPU-time limit per mutant = (its tests' time + 1 s) × multiplier × 2: 4 (not mutmut's 15) keeps a mutant
    # that makes a loop crawl from holding a worker for minutes; it still counts as a kill (timeout)
    lines += ["timeout_multiplier = 4.0", ""]
    return "\n".join(lines)


def _mutmut(venv_bin: Path, cwd: Path, *args: str, log: Path | None = None, timeout: float | None = None
            ) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PATH": f"{venv_bin}{os.pathsep}{os.environ.get('PATH', '')}", "HF_HUB_OFFLINE": "1",
           "TRANSFORMERS_OFFLINE": "1", "PYTHONDONTWRITEBYTECODE": "1", "PHYGILE_MUTATION": "1",
           # one thread per child: a forked child's OpenMP pool spins and burns its CPU-time limit (every mutant
           # then reads as a timeout), and 2 children already fill 2 cores
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = [str(venv_bin / "mutmut"), *args]
    # no stdin and a session of its own: mutmut's progress output must never touch a terminal (a background job
    # that does gets SIGTTIN/SIGTTOU and stops)
    kw: dict[str, Any] = {"cwd": cwd, "env": env, "text": True, "timeout": timeout, "stdin": subprocess.DEVNULL,
                          "start_new_session": True}
    if log is None:
        return subprocess.run(cmd, capture_output=True, **kw)
    with log.open("a") as f:
        return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, **kw)


def _exit_codes(d: Path) -> dict[str, int | None]:
    """{mutant name: mutmut exit code or None (not checked)} from the group's ``.meta`` files."""
    out: dict[str, int | None] = {}
    for meta in sorted((d / "mutants").rglob("*.py.meta")):
        out.update(json.loads(meta.read_text())["exit_code_by_key"])
    return out


def run_group(name: str, out: Path, venv_bin: Path, max_children: int, sample: int, seed: int) -> dict[str, object]:
    from mutmut.stats import status_by_exit_code

    globs, tests = GROUPS[name]
    tests = [t for t in tests if (ROOT / t).is_file()]
    d = out / name
    _copy_tree(d)
    (d / "setup.cfg").write_text(_setup_cfg(globs, tests))
    log = d / "mutmut.log"
    t0 = time.perf_counter()
    # 1) generate every mutant and the test ↔ function map (the unmatched name stops mutmut right after that)
    _mutmut(venv_bin, d, "run", "--max-children", str(max_children), "__generate_only__", log=log)
    everything = sorted(_exit_codes(d))
    chosen = sorted(random.Random(seed).sample(everything, sample)) if 0 < sample < len(everything) else everything
    # 2) run the sample (names as arguments: mutmut runs exactly these)
    status = "done"
    if chosen:
        r = _mutmut(venv_bin, d, "run", "--max-children", str(max_children), *chosen, log=log)
        if r.returncode != 0:
            status = f"mutmut run exited {r.returncode} (see mutmut.log)"
    codes = _exit_codes(d)
    counts = dict.fromkeys(STATUSES, 0)
    for m in chosen:
        st = status_by_exit_code[codes.get(m)]
        counts[st if st in counts else "suspicious"] += 1
    survivors = [m for m in chosen if status_by_exit_code[codes.get(m)] in ("survived", "no tests")]
    with (d / "survivors.txt").open("w") as f:
        for m in survivors:
            f.write(f"### {m} ({status_by_exit_code[codes.get(m)]})\n{_mutmut(venv_bin, d, 'show', m).stdout}\n")
    killed = counts["killed"] + counts["timeout"]
    denom = killed + counts["survived"] + counts["no tests"]
    return {"group": name, "files": globs, "tests": tests, "mutants_generated": len(everything),
            "mutants_run": len(chosen), **counts, "score": round(killed / denom, 4) if denom else None,
            "minutes": round((time.perf_counter() - t0) / 60, 1), "status": status, "survivors": survivors,
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")}


def markdown(rows: list[dict[str, object]], version: str) -> str:
    lines = [f"{version}", "", "| group | mutated files | generated | run | killed | timeout | survived | no tests "
             "| score | min | date |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        score = "–" if r["score"] is None else f"{100 * float(r['score']):.1f} %"
        lines.append(f"| {r['group']} | {', '.join(r['files'])} | {r['mutants_generated']} | {r['mutants_run']} | "
                     f"{r['killed']} | {r['timeout']} | {r['survived']} | {r['no tests']} | {score} | {r['minutes']} | "
                     f"{r['date']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", choices=sorted(GROUPS), help="groups to run (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "mutate")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--sample", type=int, default=150, help="mutants run per group (0: all)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sample")
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args(argv)
    if a.list:
        for k, (globs, tests) in GROUPS.items():
            print(f"{k}: {' '.join(globs)}  <-  {' '.join(tests)}")
        return 0
    venv_bin = Path(sys.executable).parent
    version = subprocess.run([str(venv_bin / "mutmut"), "--version"], capture_output=True, text=True).stdout.strip()
    a.out.mkdir(parents=True, exist_ok=True)
    scores_path = a.out / "scores.json"
    scores = json.loads(scores_path.read_text()) if scores_path.is_file() else {}
    rows = []
    for name in a.only or list(GROUPS):
        print(f"[mutate] {name} …", flush=True)
        row = run_group(name, a.out, venv_bin, a.max_children, a.sample, a.seed)
        scores[name] = row
        scores_path.write_text(json.dumps(scores, indent=2) + "\n")
        rows.append(row)
        print(f"[mutate] {name}: {row['killed']} killed, {row['survived']} survived, {row['no tests']} no tests "
              f"({row['minutes']} min, {row['status']})", flush=True)
    print(markdown(rows, version))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
