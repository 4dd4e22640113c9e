#!/usr/bin/env bash
# Thin wrapper, kept for old command lines: runs a segbench sweep as a Slurm array job plus a
# dependent collate job through `segbench sweep CONFIG --out OUT --slurm N` (the one
# implementation; README "Running on a cluster"). Extra arguments are passed to sbatch.
#
# Usage:
#   scripts/slurm_sweep.sh CONFIG OUT N_SHARDS [sbatch options...]
#   e.g. scripts/slurm_sweep.sh configs/sweeps/ablation.toml results/ablation 32 --partition=cpu --time=24:00:00
#
# Environment: SEGBENCH (binary, default target/release/segbench), THREADS (compute threads
# per task, default 1; the array asks for that many CPUs), SBATCH (the sbatch program).
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
config=$1 out=$2 n=$3
shift 3
args=()
for a in "$@"; do args+=("--sbatch-arg=$a"); done
exec "${SEGBENCH:-target/release/segbench}" --threads "${THREADS:-1}" \
  sweep "$config" --out "$out" --slurm "$n" ${SBATCH:+--sbatch "$SBATCH"} "${args[@]}"
