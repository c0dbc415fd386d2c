#!/usr/bin/env bash
# Issue 31's policy comparison: BC-RNN (low-dim) on 10 scripted source demos against 1000 that
# `demolearn multiply` makes from them, Square and Can, 3 seeds (studies/multiply_bc_rnn.toml).
#
#   studies/multiply.sh [PROFILE]     # quick (done: studies/results/multiply_bc_rnn.sql) or converge
#
# Makes the four files under data/multiply/ if they are missing (about 35 min on 2 cores), then
# trains the runs not yet done. ROOT (env, default ~/studies/multiply) holds the database
# (PROFILE.sqlite; quick's is study.sqlite) and runs/. After the study the database is dumped to
# studies/results/multiply_bc_rnn[.PROFILE].sql (commit it); a missing database is restored from
# that dump first. A killed script resumes where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
# With sched_autogroup on, `nice` does not lower a setsid session against other sessions: carry it over.
echo "$(nice)" > /proc/self/autogroup 2>/dev/null || true
PROFILE=${1:-quick}
ROOT=${ROOT:-$HOME/studies/multiply}
DL=${DL:-.venv/bin/demolearn}
D=data/multiply
if [ "$PROFILE" = quick ]; then DB=$ROOT/study.sqlite SNAP=studies/results/multiply_bc_rnn.sql
else DB=$ROOT/$PROFILE.sqlite SNAP=studies/results/multiply_bc_rnn.$PROFILE.sql; fi

mkdir -p "$ROOT" "$D"
[ -f $D/square_ph10.hdf5 ] || "$DL" generate --task square --num-demos 10 --seed 0 --out $D/square_ph10.hdf5
[ -f $D/square_x1000.hdf5 ] || "$DL" multiply $D/square_ph10.hdf5 --num-demos 1000 --workers 2 --seed 0 --out $D/square_x1000.hdf5
[ -f $D/can_ph10.hdf5 ] || "$DL" generate --task can --num-demos 10 --seed 0 --out $D/can_ph10.hdf5
[ -f $D/can_x1000.hdf5 ] || "$DL" multiply $D/can_ph10.hdf5 --num-demos 1000 --workers 2 --seed 0 --out $D/can_x1000.hdf5
if [ ! -f "$DB" ] && [ -f "$SNAP" ]; then
  "$DL" study restore "$SNAP" "$DB"
fi
snapshot() { [ ! -f "$DB" ] || "$DL" study dump "$DB" "$SNAP" --force; }
trap snapshot EXIT
RATES=()  # the quick runs' measured rates give the converge runs' expected times
[ "$DB" = "$ROOT/study.sqlite" ] || [ ! -f "$ROOT/study.sqlite" ] || RATES=(--rates "$ROOT/study.sqlite")
"$DL" study run studies/multiply_bc_rnn.toml --db "$DB" --profile "$PROFILE" --executor process \
  --max-parallel "${MAX_PARALLEL:-2}" "${RATES[@]}"
