# `python -m hrl_trpo --help`. The choices listed here are checked against conf/ by
# tests/test_cli.py, so a new option cannot be missing from them.
app_name: hrl_trpo
header: |
  hrl_trpo: TRPO (thesis Alg. 1), its variance-reduction variants (a KNN baseline, WGPPI) and
  hierarchical TRPO, run over many seeds on gymnasium envs, logged to MCAP.
footer: |
  Hydra's flags (-m, --cfg job, --info, ...) may stand anywhere on the line; --hydra-help lists
  them. HYDRA_FULL_ERROR=1 shows the traceback of an error. README.md has the rest.
template: |
  ${hydra.help.header}
  Usage:
    python -m hrl_trpo [group=option ...] [key=value ...]       one run
    python -m hrl_trpo -m seed='range(50)' [key=a,b ...]         a sweep: seed groups, one process per core
    python -m hrl_trpo -m experiment=fig3_2                      a thesis figure's sweep
    python -m hrl_trpo -m experiment=tune_wgppi                  a hyperparameter search (TPE)
    python -m hrl_trpo.report DIR [key=value ...]                the report of a sweep (--help: its keys)
    python -m hrl_trpo.sweeps.status DIR                                a run's or sweep's state, how to resume
    python -m hrl_trpo ... resume=true hydra.run.dir=DIR         continue a killed run (a sweep:
                                                                 -m ... hydra.sweep.dir=DIR)
    ./reproduce.sh [quick|full|smoke] [FIGURE ...]               regenerate the thesis's figures
    ./reproduce.sh [quick|full|smoke] beyond                     chapter 3 with PPO and REINFORCE

    hrl-trpo, hrl-trpo-report and hrl-trpo-status (installed with the package) are the same
    commands as python -m hrl_trpo, python -m hrl_trpo.report and python -m hrl_trpo.sweeps.status.

  Choices (group=option):
    algo:            vanilla, knn, linear, mlp, wgppi, centred, hier, hier_wgppi,
                     hier_wgppi_control (Fig. 4.2's control: Alg. 4 with plain TRPO steps),
                     reinforce, ppo, ppo_kl, wgppi_reinforce, wgppi_ppo
                     (beyond the thesis: first-order steps),
                     ppo_rollout (PPO on fixed-length rollouts, as Stable-Baselines3 runs it)
    env:             cartpole, cartpole_v1, acrobot, swimmer, puddle
    experiment:      demo, fig2_3, fig3_1, fig3_2, fig3_3, fig3_4, fig4_2, puddle,
                     beyond_ppo_knn, beyond_ppo_wgppi, beyond_reinforce_knn,
                     beyond_reinforce_wgppi (beyond the thesis: chapter 3 with PPO, REINFORCE),
                     tune_knn, tune_hier, tune_wgppi (sweeps and searches: use -m)
    hydra/launcher:  groups (the default of -m), groups_submitit_local, groups_slurm, slurm,
                     joblib, submitit_local, submitit_slurm, basic
    hydra/sweeper:   basic (the default of -m: Hydra's grid, each seed family checked once),
                     search (Bayesian search, Optuna's TPE)

  The config these choices give (override any key=value):

  $CONFIG
  ${hydra.help.footer}
