#!/usr/bin/env bash
# Ray's cost on real-sized runs: the same 2-run study (BC, quick profile, 10 rollouts per
# evaluation) in-process, on Ray one run at a time, and on Ray two at a time (one thread each).
#
#   benchmarks/study_ray_cost.sh DATASET.hdf5 [WORKDIR]
#
# Prints one line per setting: `ray_cost: setting=<name> wall_s=<t>`, then each database's status.
# Run it on a quiet machine; compare the walls (overhead = ray1 / inline - 1).
set -euo pipefail
dataset=$(realpath "$1")
work=${2:-$HOME/studies/raycost}
dl=$(dirname "$0")/../.venv/bin/demolearn
mkdir -p "$work"
cat > "$work/two.toml" <<TOML
name = "ray-cost"
algos = ["bc"]
seeds = 2
profile = "quick"

[[datasets]]
path = "$dataset"
type = "ph"

[overrides]
"eval.episodes" = "10"
"eval.video_episodes" = "0"
TOML
run() {
  local name=$1; shift
  rm -rf "${work:?}/$name"; mkdir -p "$work/$name"
  local t0; t0=$(date +%s.%N)
  "$dl" study run "$work/two.toml" --db "$work/$name/s.sqlite" --quiet "$@" > "$work/$name.log" 2>&1
  echo "ray_cost: setting=$name wall_s=$(echo "$(date +%s.%N) - $t0" | bc)"
}
run inline --executor inline
run ray1 --executor ray --max-parallel 1
run ray2 --executor ray --max-parallel 2
for name in inline ray1 ray2; do echo "== $name"; "$dl" study status "$work/$name/s.sqlite" | tail -3; done
