#!/usr/bin/env bash
# Why does nothing learn on Can? The cheap runs that separate the budget, the data and the recipe
# (results/study_can/diagnosis/README.md), one run at a time (one torch thread each), resumable:
# a finished run (its summary.json) is skipped, an interrupted one resumes from its checkpoint.
#
#   scripts/venv.sh scripts/can_diagnosis.sh DATA_DIR
#
# Needs DATA_DIR/can_mg_sparse.hdf5 (scripts/study_data.sh can DATA_DIR 100). Collects
# DATA_DIR/can_ph (the scripted expert at its lowest noise, sigma 0.1, 100 episodes, seed 3: robomimic's
# "proficient human" counterpart) and converts it to DATA_DIR/can_ph_sparse.hdf5 if missing.
# Runs go to DATA_DIR/can_diag/<name>; every run evaluates 50 seeded episodes (seed 1000) every
# 10,000 steps and at the end.
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
data="${1:?usage: can_diagnosis.sh DATA_DIR}"
only="${2:-}"   # optional: run only the runs whose name contains this
mg="$data/can_mg_sparse.hdf5"
ph="$data/can_ph_sparse.hdf5"
root="$data/can_diag"
[ -f "$mg" ] || { echo "can_diagnosis.sh: $mg missing: run scripts/study_data.sh can $data 100 first" >&2; exit 2; }
if [ ! -f "$ph" ]; then
    if [ ! -f "$data/can_ph.json" ]; then
        rm -rf "$data/can_ph"
        ROS_DOMAIN_ID=$(( (RANDOM % 50) + 100 )) fdq-collect --task can --episodes-per-level 100 --levels 0.1 \
            --seed 3 --out "$data/can_ph" --json "$data/can_ph.json.tmp" --quiet > "$data/collect_can_ph.log" 2>&1
        mv "$data/can_ph.json.tmp" "$data/can_ph.json"
    fi
    fdq-convert "$data/can_ph" --spec can --out "$ph" --report-json "$data/can_ph_sparse.report.json" --no-progress
fi
mkdir -p "$root"

# name dataset algo steps [extra fdq-train args...]
run() {
    local name="$1" dataset="$2" algo="$3" steps="$4"
    shift 4
    case "$name" in *"$only"*) ;; *) return 0 ;; esac
    if [ -f "$root/$name/summary.json" ]; then
        echo "[can_diagnosis] $name done" >&2
        return 0
    fi
    echo "[can_diagnosis] $name: $algo, $steps steps on $(basename "$dataset") $(date -u +%H:%M)" >&2
    local t0=$SECONDS
    fdq-train --dataset "$dataset" --algo "$algo" --steps "$steps" --seed 0 --threads 1 \
        --eval can --eval-episodes 50 --eval-seed 1000 --eval-interval 10000 --no-progress \
        --out "$root/$name" "$@" > "$root/$name.log" 2>&1
    echo "[can_diagnosis] $name finished in $(( SECONDS - t0 )) s" >&2
}

run bc_mg_10k "$mg" bc 10000
run filtered_bc_mg_10k "$mg" filtered_bc 10000
run bc_ph_10k "$ph" bc 10000
run bc_ph_50k "$ph" bc 50000
run bc_mg_50k "$mg" bc 50000
run filtered_bc_mg_50k "$mg" filtered_bc 50000

# The protocol that follows (issue 38, step 2): BCQ, the one offline-RL learner that scores on all the MG
# data, at 50,000 steps, vanilla (--pretrain-rate 0: fdq-train's default for a Q-network algorithm is 0.1)
# against pretrained (the study's rate, 0.1: the first 5,000 steps on forward dynamics), seeds 0-2.
run bcq_pre_mg_50k_s0 "$mg" bcq 50000 --pretrain-rate 0.1
run bcq_mg_50k "$mg" bcq 50000 --pretrain-rate 0
for seed in 1 2; do
    run "bcq_mg_50k_s$seed" "$mg" bcq 50000 --pretrain-rate 0 --seed "$seed"
    run "bcq_pre_mg_50k_s$seed" "$mg" bcq 50000 --pretrain-rate 0.1 --seed "$seed"
done

# The table of what has finished (and the curve points of what is running), for the README; the JSON
# (last line) is what results/study_can/diagnosis/runs.json holds.
python - "$root" <<'PY'
import csv, json, sys
from pathlib import Path

root = Path(sys.argv[1])
rows = []
for run in sorted(p for p in root.iterdir() if p.is_dir()):
    curve = {}
    if (run / "metrics.csv").exists():
        for step, metric, value in csv.reader((run / "metrics.csv").open()):
            if metric in ("eval/success_rate", "eval/shaped_return_mean"):
                curve.setdefault(int(step), {})[metric.split("/")[1]] = float(value)
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else None
    rows.append({"run": run.name, "finished": summary is not None,
                 "transitions": summary["transitions"] if summary else None,
                 "curve": {str(k): v for k, v in sorted(curve.items())}})
    print(f"| {run.name} | {'done' if summary else 'running'} | "
          + " / ".join(f"{int(k) // 1000}k: {100 * v.get('success_rate', float('nan')):.0f}%"
                       for k, v in sorted(curve.items())) + " |")
print(json.dumps(rows))
PY
exit
}
