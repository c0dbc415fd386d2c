#!/usr/bin/env bash
# Issue 13, part 3: the paper's lesson studies on generated data, quick profile, 3 seeds, low-dim.
#
#   studies/lessons.sh [SEEDS]      # e.g. "0" first, then "1", then "2"; default 0,1,2
#
# ROOT (env, default ~/studies/lessons) holds study.sqlite, datasets/ and runs/. Every study is
# registered whole (its tables list all its runs); `--only seed=...` decides what trains now, so
# one seed of every lesson comes before the next seed of any. After each study the database is
# dumped as SQL text (`demolearn study dump`) to studies/results/lessons.sql (commit it): on a machine whose home
# was wiped this script restores it first and trains only the runs not yet done.
#
# The studies (run counts at 3 seeds):
#   core         Lift, Can x PH, MH, MG x BC, BC-RNN, BCQ, CQL           72 runs (L1, L2, L3)
#   mh-quality   Can MH worse / okay / better and the pairs, BC-RNN      18 runs (MH quality)
#   dataset-size Can PH, MH at 20 / 50 / 100 %, BC-RNN                   18 runs, 6 shared with core (L5)
# Selection (L3) reads core's runs: `demolearn study table DB --study core --criterion ...`.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${ROOT:-$HOME/studies/lessons}
DB=$ROOT/study.sqlite
SNAP=studies/results/lessons.sql
SEEDS=${1:-0,1,2}
DL=${DL:-.venv/bin/demolearn}
RUN=(study run --db "$DB" --executor process --max-parallel "${MAX_PARALLEL:-2}" --obs low_dim --profile quick
     --seeds 3 --only "seed=$SEEDS")

if [ ! -f "$DB" ] && [ -f "$SNAP" ]; then
  "$DL" study restore "$SNAP" "$DB"
fi
snapshot() { [ ! -f "$DB" ] || "$DL" study dump "$DB" "$SNAP"; }
trap snapshot EXIT

# core first, CQL included (18-25 min a run here: 3000 steps at batch 256), so that every table of
# issue 13's parts 1 and 2 (MG, CQL) gains a seed before the BC-RNN-only studies do
"$DL" "${RUN[@]}" core --tasks lift,can --datasets ph,mh,mg --algos bc,bc_rnn,bcq,cql
snapshot
"$DL" "${RUN[@]}" dataset-size --tasks can --datasets ph,mh --algos bc_rnn
snapshot
"$DL" "${RUN[@]}" mh-quality --tasks can --datasets mh --algos bc_rnn
