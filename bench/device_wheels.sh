#!/usr/bin/env bash
# Prepare the wheels the GPU machine's image lacks for bench/device_check.sh (issue #13), on this machine.
#
# The device machine reaches no package index and has Python 3.12 with a CUDA PyTorch; the packages below are
# downloaded here at the versions of requirements.lock as cp312 manylinux wheels into .whl/ (git-ignored), and
# files are split so that each .whl/<n>/ folder stays under the 64 MiB a device call may carry (warp-lang alone is
# ~150 MB). Carry one folder per call on a warm machine (ignored paths stay there between calls), the last call
# runs the check:  run(carry=[".whl/1"], command="true"), run(carry=[".whl/2"], ...), ...,
# run(carry=[".whl/<last>"], command="bash bench/device_check.sh").  docs/scale.md has the procedure.
set -euo pipefail
cd "$(dirname "$0")/.."
PKGS="mujoco mujoco-core glfw PyOpenGL rsl-rl-lib tensordict pyvers GitPython gitdb smmap pydot lz4 zstandard
      warp-lang mujoco-warp etils"
PY=${PY:-.venv/bin/python}
pins=()
for p in $PKGS; do
  pin=$(grep -i "^${p}==" requirements.lock) || { echo "device_wheels: $p is not pinned in requirements.lock" >&2; exit 1; }
  pins+=("$pin")
done
rm -rf .whl/dl .whl/[0-9]*
mkdir -p .whl/dl
$PY -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d .whl/dl "${pins[@]}"
# the Menagerie G1 (MJCF + meshes, 38 MB) as a tar instead of its 100 MB assets wheel: device_check.sh unpacks it
g1=$($PY -c "from phygile.robot.g1 import default_mjcf_path; print(default_mjcf_path().parent)")
tar -C "$(dirname "$g1")" -cf .whl/dl/g1.tar "$(basename "$g1")"
# split big files into 40 MiB parts (reassembled by device_check.sh), then pack the pieces into folders <= 56 MiB
(cd .whl/dl && for f in *.whl *.tar; do
  if [ "$(stat -c %s "$f")" -gt $((40 * 1024 * 1024)) ]; then split -b 40M -d "$f" "$f.part-" && rm "$f"; fi
done)
n=1; used=0
for f in $(ls -S .whl/dl); do
  size=$(stat -c %s ".whl/dl/$f")
  if [ $((used + size)) -gt $((56 * 1024 * 1024)) ]; then n=$((n + 1)); used=0; fi
  mkdir -p ".whl/$n" && mv ".whl/dl/$f" ".whl/$n/" && used=$((used + size))
done
rmdir .whl/dl
grep -qxF '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
du -sh .whl/[0-9]* | sed 's/^/device_wheels: /'
