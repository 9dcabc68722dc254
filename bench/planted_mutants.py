"""Re-check the four planted bugs of issue #18: each must fail ``tests/test_mutants.py`` (and, with
``--premise``, is shown to pass the committed versions of the older test files).

Every mutant is applied to a **copy** of the repository (``--out``, default ``build/planted``), never to the
working tree, and the tests run there (``python -m pytest`` from the copy puts the mutated ``phygile`` first on
``sys.path``; the script checks that the copy's package is the one imported).

    python bench/planted_mutants.py              # the 4 mutants × tests/test_mutants.py
    python bench/planted_mutants.py --premise    # also the committed (HEAD) test files (pre-#18: all pass)
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name → (file, original line(s), mutated line(s)): one-line bugs as planted by the reviewer
MUTANTS: dict[str, tuple[str, str, str]] = {
    "rewards_lin_vel_mean": (
        "phygile/gmt/mdp/rewards.py",
        "return (ref.body_lin_vel[:, t] - state.body_lin_vel[:, t]).square().sum(-1).mean(-1)",
        "return (ref.body_lin_vel[:, t] - state.body_lin_vel[:, t]).square().mean(-1).mean(-1)"),
    "env_reference_before_counter": (
        "phygile/gmt/env.py",
        "        self.episode_length_buf += 1\n\n        ref = self.reference()\n",
        "        ref = self.reference()\n        self.episode_length_buf += 1\n\n"),
    "ingest_slerp_swapped": (
        "phygile/data/ingest.py",
        "quat_slerp(clip.root_quat[i0], clip.root_quat[i1], w[:, 0])",
        "quat_slerp(clip.root_quat[i1], clip.root_quat[i0], w[:, 0])"),
    "features_contacts_swapped": (
        "phygile/features/extract.py",
        "foot = [VEL_POINTS.index(n) for n in FOOT_CONTACT_BODIES]",
        "foot = [VEL_POINTS.index(n) for n in FOOT_CONTACT_BODIES[2:] + FOOT_CONTACT_BODIES[:2]]"),
}
#: the test files of the mutants' modules; ``--premise`` runs their committed (HEAD) versions on each mutant
PREMISE = ["tests/test_gmt_mdp.py", "tests/test_gmt_env.py", "tests/test_ingest.py", "tests/test_features.py",
           "tests/test_mirror_asfo.py"]
COPY = ["phygile", "tests", "pyproject.toml", "params.yaml"]


def _copy(dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for name in COPY:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__", ".hypothesis"))
        elif src.is_file():
            shutil.copy2(src, dst / name)


def _pytest(cwd: Path, tests: list[str]) -> list[str]:
    """The failing test ids ([] when all pass) of ``tests`` run in the copy ``cwd``."""
    probe = subprocess.run([sys.executable, "-c", "import phygile; print(phygile.__file__)"], cwd=cwd,
                           capture_output=True, text=True)
    if not probe.stdout.startswith(str(cwd)):
        raise RuntimeError(f"phygile imported from {probe.stdout.strip()}, not from the mutated copy {cwd}")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", "--tb=no", *tests],
                       cwd=cwd, capture_output=True, text=True)
    failed = [ln.split()[1] for ln in r.stdout.splitlines() if ln.startswith(("FAILED ", "ERROR "))]
    return failed or ([f"pytest exit {r.returncode}"] if r.returncode else [])


def _head_tests(dst: Path) -> None:
    """Overwrite the copy's PREMISE test files with their committed (HEAD) versions."""
    for t in PREMISE:
        shown = subprocess.run(["git", "show", f"HEAD:{t}"], cwd=ROOT, capture_output=True, text=True)
        if shown.returncode == 0:
            (dst / t).write_text(shown.stdout)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "planted")
    ap.add_argument("--premise", action="store_true", help="also run the HEAD test files on each mutant")
    a = ap.parse_args(argv)
    ok = True
    baseline: set[str] = set()
    if a.premise:  # HEAD test files on the unmutated copy: what fails there is not the mutants' doing
        dst = a.out / "unmutated"
        _copy(dst)
        _head_tests(dst)
        baseline = set(_pytest(dst, PREMISE))
        print(f"{'(unmutated)':30s} HEAD tests: {'fail: ' + ', '.join(sorted(baseline)) if baseline else 'pass'}")
    for name, (rel, old, new) in MUTANTS.items():
        dst = a.out / name
        _copy(dst)
        path = dst / rel
        text = path.read_text()
        if text.count(old) != 1:
            print(f"{name}: the original line is not (once) in {rel}; the module changed, update MUTANTS")
            ok = False
            continue
        path.write_text(text.replace(old, new))
        failed = _pytest(dst, ["tests/test_mutants.py"])
        killed = bool(failed)
        line = f"{name:30s} tests/test_mutants.py: {'KILLED by ' + ', '.join(failed) if killed else 'SURVIVED'}"
        if a.premise:  # the committed (HEAD) versions of the module's test files
            _head_tests(dst)
            head = [t for t in _pytest(dst, PREMISE) if t not in baseline]
            line += f"\n{'':30s} HEAD tests: {'fail: ' + ', '.join(head) if head else 'pass (the mutant survives them)'}"
        print(line, flush=True)
        ok &= killed
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
