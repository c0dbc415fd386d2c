#!/usr/bin/env bash
# What a refactor must not change, written as text files to compare before and after (diff -r):
#   plans/     `study show` of every built-in study and committed spec, at every profile: run hashes,
#              which hash each run's whole resolved config (so config resolution and presets are in it)
#   train/     a few CLI trainings (1 epoch of 5 steps, no rollouts): config.json and the parameters' sha256
#   generate/  2 demos per task (PH; Lift MH, Can MG, Can paired): the arrays' sha256, per dataset
#   study/     the committed lessons dump restored: status, table --with-paper, lessons
#   dataset/   `dataset info --json` and `dataset validate` of a generated file
#
#   diagnostics/fingerprint.sh OUT_DIR            # with DL=<demolearn> and PYTHONPATH=<checkout> for another tree
# Run it from outside a checkout (Python puts the working folder before PYTHONPATH).
set -euo pipefail
OUT=$(realpath -m "$1")
SRC=$(cd "$(dirname "$0")/.." && pwd)
DL=${DL:-$SRC/.venv/bin/demolearn}
PY=$(dirname "$DL")/python
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"/{plans,train,generate,study,dataset}
cd "$TMP"

ALGOS=bc,bc_rnn,bc_transformer,hbc,bcq,cql,iris,iql,td3_bc,diffusion_policy
for spec in core mh-quality dataset-size obs-ablation hyper-ablation selection; do
  for profile in quick paper converge; do
    "$DL" study show "$spec" --profile "$profile" --db "$TMP/plan.sqlite" > "$OUT/plans/$spec.$profile.txt" 2>&1 || true
  done
done
"$DL" study show core --algos "$ALGOS" --db "$TMP/plan.sqlite" > "$OUT/plans/core.all-algos.txt" 2>&1 || true
for toml in "$SRC"/studies/*.toml; do
  [ -f "$toml" ] || continue
  "$DL" study show "$toml" --db "$TMP/plan.sqlite" > "$OUT/plans/$(basename "$toml" .toml).toml.txt" 2>&1 || true
done
sed -i "s#$TMP#TMP#g; s#$SRC#SRC#g" "$OUT"/plans/*.txt

arrays_sha() {  # every dataset's bytes, by name, ignoring dates and versions in attributes
  "$PY" - "$1" <<'EOF'
import hashlib, sys, h5py
def visit(name, obj):
    if isinstance(obj, h5py.Dataset):
        print(name, obj.dtype, obj.shape, hashlib.sha256(obj[()].tobytes()).hexdigest()[:16])
with h5py.File(sys.argv[1], "r") as f:
    f.visititems(visit)
    print("env_args", f["data"].attrs.get("env_args"))
EOF
}

"$DL" generate --task lift --num-demos 2 --seed 0 --out "$TMP/lift.hdf5" > /dev/null 2>&1
for task in can square transport tool_hang; do
  "$DL" generate --task "$task" --num-demos 2 --seed 0 --out "$TMP/$task.hdf5" > /dev/null 2>&1
done
"$DL" generate --task lift --recipe mh --num-demos 2 --seed 0 --out "$TMP/lift_mh.hdf5" > /dev/null 2>&1
"$DL" generate --task can --recipe mg --num-demos 2 --seed 0 --out "$TMP/can_mg.hdf5" > /dev/null 2>&1
"$DL" generate --task can --recipe paired --num-demos 2 --seed 0 --out "$TMP/can_paired.hdf5" > /dev/null 2>&1
for f in "$TMP"/*.hdf5; do arrays_sha "$f" > "$OUT/generate/$(basename "$f" .hdf5).txt"; done

"$DL" dataset info "$TMP/lift.hdf5" --json | sed "s#$TMP#TMP#g" > "$OUT/dataset/info.json"
"$DL" dataset validate "$TMP/lift.hdf5" 2>&1 | sed "s#$TMP#TMP#g" > "$OUT/dataset/validate.txt" || true

"$DL" generate --task lift --num-demos 20 --seed 0 --out "$TMP/lift20.hdf5" > /dev/null 2>&1
for algo in bc bc_rnn diffusion_policy cql; do
  "$DL" train --algo "$algo" --dataset "$TMP/lift20.hdf5" --out "$TMP/run_$algo" --profile quick \
    --set train.num_epochs=1 --set train.steps_per_epoch=5 --set train.batch_size=8 --set eval.every_epochs=0 \
    --set train.deterministic=true > /dev/null 2>&1
  "$PY" - "$TMP/run_$algo" <<'EOF' > "$OUT/train/$algo.txt"
import hashlib, json, sys, torch
run = sys.argv[1]
cfg = json.load(open(f"{run}/config.json"))
cfg.pop("out_dir", None); cfg.pop("dataset", None)
print(json.dumps(cfg, indent=1, sort_keys=True))
nets = torch.load(f"{run}/checkpoints/last.pt", map_location="cpu", weights_only=False)["algo_state"]["nets"]
for k in sorted(nets):
    print(k, hashlib.sha256(nets[k].float().numpy().tobytes()).hexdigest()[:16])
EOF
done

"$DL" study restore "$SRC/benchmarks/studies/results/lessons.sql" "$TMP/lessons.sqlite" > /dev/null 2>&1 \
  || "$DL" study restore "$SRC/studies/results/lessons.sql" "$TMP/lessons.sqlite" > /dev/null 2>&1
for s in core dataset-size mh-quality; do
  "$DL" study status "$TMP/lessons.sqlite" --study "$s" > "$OUT/study/status.$s.txt" 2>&1 || true
  "$DL" study table "$TMP/lessons.sqlite" --study "$s" --with-paper > "$OUT/study/table.$s.txt" 2>&1 || true
  "$DL" study table "$TMP/lessons.sqlite" --study "$s" --criterion best,last --format csv > "$OUT/study/table.$s.csv" 2>&1 || true
done
"$DL" study lessons "$TMP/lessons.sqlite" > "$OUT/study/lessons.txt" 2>&1 || true
sed -i "s#$TMP#TMP#g" "$OUT"/study/*
echo "fingerprint: $(find "$OUT" -type f | wc -l) files in $OUT"
