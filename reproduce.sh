#!/usr/bin/env bash
# Reproduce the thesis's experiments and regenerate their figures and statistics.
#
#   ./reproduce.sh [PROFILE] [FIGURE ...]
#   ./reproduce.sh --help     this text
#
# PROFILE  full   the presets as they are: the thesis's seed counts and our iteration counts
#          quick  6 paired seeds (2 for fig2_3) and fewer iterations, the same code paths:
#                 the script estimates its time as it goes; curves, not verdicts: 6 pairs is
#                 the fewest one Wilcoxon test can call p < 0.05, and a figure's Holm family
#                 of tests needs more, so its claims stay undecided
#          smoke  2 seeds, 2 iterations, tiny batches: checks the pipeline end to end (CI)
#          demo   the small default experiment only (what `make demo` runs)
# FIGURE   fig2_3 fig3_1 fig3_2 fig3_3 fig3_4 fig4_2 puddle (default: all of them)
#          beyond: beyond the thesis, never part of the default: chapter 3's KNN baseline and
#                  WGPPI with PPO and REINFORCE on Fig. 3.1's and Figs. 3.2-3.4's settings,
#                  the presets beyond_ppo_knn beyond_ppo_wgppi beyond_reinforce_knn
#                  beyond_reinforce_wgppi (beyond_ppo, beyond_reinforce: a method's two)
#
# `./reproduce.sh fig3_1` runs one figure at full scale. Sweeps go to $RUNS/PROFILE/FIG (RUNS
# defaults to runs/reproduce), reports to $REPORTS/PROFILE/FIG/report.md (REPORTS defaults to
# reports). Seeds run as seed groups (hydra/launcher=groups: the seeds of a configuration trained
# together, JOBS=N processes, default one per core). EXTRA="key=value ..." adds Hydra overrides
# to every sweep, REPORT_EXTRA="key=value ..." to every report. RESUME=1 continues the sweeps already there (killed ones go on from their
# checkpoints, finished jobs are kept) instead of moving them aside. Stops at the first failure
# (exit 1). A sweep or report refused for a bad EXTRA, REPORT_EXTRA or JOBS exits 2 with its
# one line; a refused sweep writes nothing (a sweep moved aside for it is moved back).
#
# A figure's split claim (Fig. 2.3's: gamma 0.9999 against the preset's 0.99) runs its other
# arm as a sweep of its own, $RUNS/PROFILE/FIG.KEY-VALUE, reported with the preset's.
#
# At full scale a figure's claims follow the sequential rule (docs/statistics.md): tested at
# the thesis's seed count, and while one is undecided, seeds are added up to the next look (50,
# then 100, the cap) as a sweep of their own, $RUNS/full/FIG.seedsLO-HI, and the report is
# made again over every block, each look at its share of alpha. SEQUENTIAL=0 stops at the
# thesis's seeds.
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
BEYOND_PPO=(beyond_ppo_knn beyond_ppo_wgppi)
BEYOND_REINFORCE=(beyond_reinforce_knn beyond_reinforce_wgppi)

profile=full
case "${1:-}" in
  full|quick|smoke|demo) profile=$1; shift ;;
esac
figures=()
for fig in "$@"; do  # the beyond targets name their presets
  case $fig in
    beyond) figures+=("${BEYOND_PPO[@]}" "${BEYOND_REINFORCE[@]}") ;;
    beyond_ppo) figures+=("${BEYOND_PPO[@]}") ;;
    beyond_reinforce) figures+=("${BEYOND_REINFORCE[@]}") ;;
    *) figures+=("$fig") ;;
  esac
done
if [[ ${#figures[@]} -eq 0 ]]; then
  if [[ $profile == demo ]]; then figures=(demo); else figures=("${ALL[@]}"); fi
fi
for fig in "${figures[@]}"; do
  if [[ ! $fig =~ ^[a-z0-9_]+$ || ! -f conf/experiment/$fig.yaml ]]; then
    echo "reproduce.sh: unknown figure '$fig' (one of: ${ALL[*]} demo beyond)" >&2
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
        fig3_1|beyond_*_knn) echo "seed='range(6)' iterations=30" ;;
        fig3_2|fig3_3|fig3_4|beyond_*_wgppi) echo "seed='range(6)' iterations=150" ;;
        fig4_2) echo "seed='range(6)' iterations=150" ;;
        puddle) echo "seed='range(6)' iterations=40" ;;
      esac ;;
  esac
}

# Relative cost of each figure (seconds of the quick profile on 2 cores, measured), for the
# estimate of what remains; every profile scales it by the pace measured so far. The beyond
# presets': one seed's CPU time at 20 (knn) or 100 (wgppi) iterations, scaled to the profile.
cost() {
  case $1 in
    fig2_3) echo 42 ;; fig3_1) echo 254 ;; fig3_2) echo 42 ;; fig3_3) echo 54 ;;
    fig3_4) echo 82 ;; fig4_2) echo 142 ;; puddle) echo 94 ;;
    beyond_ppo_knn) echo 440 ;; beyond_ppo_wgppi) echo 420 ;;
    beyond_reinforce_knn) echo 90 ;; beyond_reinforce_wgppi) echo 64 ;; *) echo 30 ;;
  esac
}

total=0
for fig in "${figures[@]}"; do total=$((total + $(cost "$fig"))); done
done_cost=0
start=$(date +%s)
n=${#figures[@]}
i=0
# One sweep into $2 with the extra overrides $3 (resumed with RESUME=1, else moved aside).
# A refused sweep (exit 2: a bad EXTRA or JOBS) writes nothing: the sweep moved aside for it
# is moved back, and the script exits 2 too.
sweep_into() {  # $1 = figure, $2 = sweep dir, $3 = extra overrides
  local resume= aside= status=0
  if [[ -d $2 && -n ${RESUME:-} ]]; then
    echo "[$i/$n] $1: $2 exists; resuming it (RESUME=1)"
    resume=resume=true
  elif [[ -d $2 ]]; then
    aside=$2.old.$(date +%s)
    echo "[$i/$n] $1: $2 exists; moving it to $aside"
    mv "$2" "$aside"
  fi
  echo "[$i/$n] $1 ($profile): python -m hrl_trpo -m experiment=$1 $(overrides "$1") $3"
  # shellcheck disable=SC2046  # the overrides are words, quoted for Hydra above
  eval "$PY" -m hrl_trpo -m "experiment=$1" $(overrides "$1") "${EXTRA:-}" "$3" $resume \
    hydra/launcher=groups "hydra.launcher.n_jobs=$JOBS" "hydra.sweep.dir=$2" || status=$?
  if [[ $status == 2 && ! -e $2 ]]; then
    if [[ -n $aside ]]; then
      mv "$aside" "$2"
      echo "[$i/$n] $1: the sweep was refused; $2 is back where it was"
    fi
    exit 2
  elif [[ $status != 0 ]]; then
    echo "reproduce.sh: $1 failed (exit $status); its runs so far are in $2" >&2
    exit 1
  fi
}

# The report of figure $1 over the sweeps $3..., as $REPORTS/$2.
report() {  # $1 = figure, $2 = name, $3... = sweep dirs
  local fig=$1 name=$2; shift 2
  local dirs; dirs=$(IFS=,; echo "$*")
  # shellcheck disable=SC2086  # REPORT_EXTRA is words
  "$PY" -m hrl_trpo.report "sweep_dirs=[$dirs]" "name=$name" "figure=$fig" \
    "out_dir=$REPORTS/$name" ${REPORT_EXTRA:-} \
    || { local status=$?; [[ $status == 2 ]] && exit 2  # refused: its own line says why
         echo "reproduce.sh: the report of $fig failed (exit $status)" >&2; exit 1; }
}

for fig in "${figures[@]}"; do
  i=$((i + 1))
  name=$profile/$fig
  [[ $profile == "$fig" ]] && name=$profile   # demo: runs/reproduce/demo, reports/demo
  sweep=$RUNS/$name
  t0=$(date +%s)
  sweep_into "$fig" "$sweep" ""
  dirs=("$sweep")
  # A split claim's other arm (Fig. 2.3's gamma 0.9999): the preset swept again with it.
  arms=$("$PY" -m hrl_trpo.report.looks --arms "$fig") || exit 1
  for arm in $arms; do
    sweep_into "$fig" "$sweep.${arm//=/-}" "$arm"
    dirs+=("$sweep.${arm//=/-}")
  done
  report "$fig" "$name" "${dirs[@]}"
  # The sequential rule (docs/statistics.md): while a claim is undecided at a look, the seeds
  # up to the next look, as their own sweep, then the report over every block.
  while [[ $profile == full && ${SEQUENTIAL:-1} != 0 ]]; do
    [[ -f $REPORTS/$name/claims.json ]] || break
    look=$("$PY" -m hrl_trpo.report.looks "$REPORTS/$name/claims.json") || exit 1
    [[ -n $look ]] || break
    read -r lo hi <<<"$look"
    block=$sweep.seeds$lo-$((hi - 1))
    if [[ " ${dirs[*]} " == *" $block "* ]]; then
      echo "reproduce.sh: $fig: $block ran and its claims still need it; see its failed runs" >&2
      exit 1
    fi
    echo "[$i/$n] $fig: a claim is undecided at $lo seeds; adding seeds $lo-$((hi - 1)) (the next look)"
    sweep_into "$fig" "$block" "seed='range($lo,$hi)'"
    dirs+=("$block")
    report "$fig" "$name" "${dirs[@]}"
  done
  now=$(date +%s)
  done_cost=$((done_cost + $(cost "$fig")))
  elapsed=$((now - start))
  remaining=$(( elapsed * (total - done_cost) / (done_cost > 0 ? done_cost : 1) ))
  printf '[%d/%d] %s done in %ds (total %ds); about %ds remain\n' \
    "$i" "$n" "$fig" $((now - t0)) "$elapsed" "$remaining"
done
echo "reproduce.sh: $profile finished in $(( $(date +%s) - start ))s; reports in $REPORTS/$profile/"
