#!/usr/bin/env bash
# Reproduce the thesis's experiments and regenerate their figures and statistics.
#
#   ./reproduce.sh [PROFILE] [FIGURE ...]
#   ./reproduce.sh --help     this text
#
# PROFILE  full   the presets as they are: the thesis's seed counts and our iteration counts
#          quick  6 paired seeds (2 for fig2_3) and fewer iterations, the same code paths:
#                 ~10 min on 2 cores; 6 pairs is the fewest a Wilcoxon test can call p < 0.05
#          smoke  2 seeds, 2 iterations, tiny batches: checks the pipeline end to end (CI)
#          demo   the small default experiment only (what `make demo` runs)
# FIGURE   fig2_3 fig3_1 fig3_2 fig3_3 fig3_4 fig4_2 puddle (default: all of them)
#
# `./reproduce.sh fig3_1` runs one figure at full scale. Sweeps go to $RUNS/PROFILE/FIG (RUNS
# defaults to runs/reproduce), reports to $REPORTS/PROFILE/FIG/report.md (REPORTS defaults to
# reports). Seeds run as seed groups (hydra/launcher=groups: the seeds of a configuration trained
# together, JOBS=N processes, default one per core). EXTRA="key=value ..." adds Hydra overrides
# to every sweep. RESUME=1 continues the sweeps already there (killed ones go on from their
# checkpoints, finished jobs are kept) instead of moving them aside. Stops at the first failure.
set -euo pipefail

usage() {  # the comment above, without its '#'
  sed -n '2,/^set -euo/{/^set -euo/d; s/^# \{0,1\}//; s/^#$//; p;}' "$0"
}
case "${1:-}" in
  -h|--help) usage; exit 0 ;;
  -*) echo "reproduce.sh: unknown option '$1' (./reproduce.sh --help gives the usage)" >&2; exit 2 ;;
esac
cd "$(dirname "$0")"

PY=${PYTHON:-python}
if [[ -x .venv/bin/python && -z "${PYTHON:-}" ]]; then PY=.venv/bin/python; fi
JOBS=${JOBS:--1}
RUNS=${RUNS:-runs/reproduce}
REPORTS=${REPORTS:-reports}
ALL=(fig2_3 fig3_1 fig3_2 fig3_3 fig3_4 fig4_2 puddle)

profile=full
case "${1:-}" in
  full|quick|smoke|demo) profile=$1; shift ;;
esac
figures=("$@")
if [[ ${#figures[@]} -eq 0 ]]; then
  if [[ $profile == demo ]]; then figures=(demo); else figures=("${ALL[@]}"); fi
fi
for fig in "${figures[@]}"; do
  if [[ ! -f conf/experiment/$fig.yaml ]]; then
    echo "reproduce.sh: unknown figure '$fig' (one of: ${ALL[*]} demo)" >&2
    exit 2
  fi
done

# Per-profile overrides. Hydra's sweep syntax is quoted so the shell passes it through as is.
overrides() {  # $1 = figure
  case $profile in
    full|demo) ;;
    smoke)  # Alg. 4 has no algo.batch_steps (its record_steps): those figures keep their batches
      case $1 in
        fig4_2|puddle) echo "seed=0,1 iterations=2 env.max_episode_steps=40" ;;
        *) echo "seed=0,1 iterations=2 algo.batch_steps=60 env.max_episode_steps=40" ;;
      esac ;;
    quick)
      case $1 in
        fig2_3) echo "seed=0,1 iterations=15" ;;
        fig3_1) echo "seed='range(6)' iterations=30" ;;
        fig3_2|fig3_3|fig3_4) echo "seed='range(6)' iterations=150" ;;
        fig4_2) echo "seed='range(6)' iterations=150" ;;
        puddle) echo "seed='range(6)' iterations=40" ;;
      esac ;;
  esac
}

# Relative cost of each figure (seconds of the quick profile on 2 cores, measured), for the
# estimate of what remains; every profile scales it by the pace measured so far.
cost() {
  case $1 in
    fig2_3) echo 42 ;; fig3_1) echo 254 ;; fig3_2) echo 42 ;; fig3_3) echo 54 ;;
    fig3_4) echo 82 ;; fig4_2) echo 142 ;; puddle) echo 94 ;; *) echo 30 ;;
  esac
}

total=0
for fig in "${figures[@]}"; do total=$((total + $(cost "$fig"))); done
done_cost=0
start=$(date +%s)
n=${#figures[@]}
i=0
for fig in "${figures[@]}"; do
  i=$((i + 1))
  name=$profile/$fig
  [[ $profile == "$fig" ]] && name=$profile   # demo: runs/reproduce/demo, reports/demo
  sweep=$RUNS/$name
  resume=
  if [[ -d $sweep && -n ${RESUME:-} ]]; then
    echo "[$i/$n] $fig: $sweep exists; resuming it (RESUME=1)"
    resume=resume=true
  elif [[ -d $sweep ]]; then
    echo "[$i/$n] $fig: $sweep exists; moving it to $sweep.old.$(date +%s)"
    mv "$sweep" "$sweep.old.$(date +%s)"
  fi
  echo "[$i/$n] $fig ($profile): python -m hrl_trpo -m experiment=$fig $(overrides "$fig")"
  t0=$(date +%s)
  # shellcheck disable=SC2046  # the overrides are words, quoted for Hydra above
  eval "$PY" -m hrl_trpo -m "experiment=$fig" $(overrides "$fig") "${EXTRA:-}" $resume \
    hydra/launcher=groups "hydra.launcher.n_jobs=$JOBS" "hydra.sweep.dir=$sweep" \
    || { echo "reproduce.sh: $fig failed (exit $?); its runs so far are in $sweep" >&2; exit 1; }
  "$PY" -m hrl_trpo.report "sweep_dirs=[$sweep]" "name=$name" "figure=$fig" \
    "out_dir=$REPORTS/$name" \
    || { echo "reproduce.sh: the report of $fig failed (exit $?)" >&2; exit 1; }
  now=$(date +%s)
  done_cost=$((done_cost + $(cost "$fig")))
  elapsed=$((now - start))
  remaining=$(( elapsed * (total - done_cost) / (done_cost > 0 ? done_cost : 1) ))
  printf '[%d/%d] %s done in %ds (total %ds); about %ds remain\n' \
    "$i" "$n" "$fig" $((now - t0)) "$elapsed" "$remaining"
done
echo "reproduce.sh: $profile finished in $(( $(date +%s) - start ))s; reports in $REPORTS/$profile/"
