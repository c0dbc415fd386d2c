#!/usr/bin/env bash
# Issue 32: the paper's lessons at convergence (the `converge` profile: the paper's hyperparameters,
# rollouts every 1000 steps, stopped once the best success rate has not improved for 5 evaluations
# or is 100%, at least 10 evaluations, at most the paper's 200k steps), low-dim, 3 seeds.
#
#   studies/converge.sh [SEEDS]      # e.g. "0" first, then "1", then "2"; default 0,1,2
#
# ROOT (env, default ~/studies/converge) holds study.sqlite, datasets/ and runs/. After each study
# the database is dumped as SQL text to studies/results/converge.sql (commit it): on a
# machine whose home was wiped this script restores it first and trains only the runs not yet done.
# A killed script resumes where it stopped (runs resume from their last.pt).
#
#   core          Can PH, MH x BC, BC-RNN (L1, L2)                                              12 runs
#   dataset-size  Can PH, MH at 20 / 50 / 100 % x BC-RNN (L5; the 100 % runs are core's)        12 more
#   selection     Square, Transport PH x BC, BC-RNN: best vs lowest validation loss vs last   12 runs
set -euo pipefail
cd "$(dirname "$0")/.."
# With sched_autogroup on, `nice` does not lower a setsid session against other sessions: carry it over.
echo "$(nice)" > /proc/self/autogroup 2>/dev/null || true
ROOT=${ROOT:-$HOME/studies/converge}
DB=$ROOT/study.sqlite
SNAP=studies/results/converge.sql
SEEDS=${1:-0,1,2}
DL=${DL:-.venv/bin/demolearn}
RUN=(study run --db "$DB" --executor process --max-parallel "${MAX_PARALLEL:-2}" --obs low_dim --profile converge
     --seeds 3 --only "seed=$SEEDS")

mkdir -p "$ROOT"
if [ ! -f "$DB" ] && [ -f "$SNAP" ]; then
  "$DL" study restore "$SNAP" "$DB"
fi
snapshot() { [ ! -f "$DB" ] || "$DL" study dump "$DB" "$SNAP" --force; }
trap snapshot EXIT
# Expected times for runs with no done run here yet (BC-RNN, Transport): the lesson studies'
# measured rates (quick profile, studies/results/lessons.sql), restored once beside the database.
RATES_DB=$ROOT/lessons-rates.sqlite
[ -f "$RATES_DB" ] || "$DL" study restore studies/results/lessons.sql "$RATES_DB"
RUN+=(--rates "$RATES_DB")

# Can's studies first: they stop soonest (a run at 100% stops at its 10th evaluation) and give
# L1 and L5 at convergence; Square and Transport (selection) take the longest. STUDIES picks and
# orders them (default below); a run part-done when the order changed resumes from its last.pt.
for study in ${STUDIES:-core dataset-size selection}; do
  case $study in
    core) "$DL" "${RUN[@]}" core --tasks can --datasets ph,mh --algos bc,bc_rnn ;;
    dataset-size) "$DL" "${RUN[@]}" dataset-size --tasks can --datasets ph,mh --algos bc_rnn ;;
    selection) "$DL" "${RUN[@]}" selection --tasks square,transport --datasets ph --algos bc,bc_rnn ;;
    *) echo "converge.sh: unknown study '$study' in STUDIES (core, dataset-size, selection)" >&2; exit 2 ;;
  esac
  snapshot
done
