"""The seed-group launchers' config schemas, registered in Hydra's ConfigStore as this module is
imported (by Hydra's plugin scan, or by ``hrl_trpo.config``): ``hydra/launcher=groups`` (the
default of ``-m``), ``groups_submitit_local`` and ``groups_slurm``."""

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore
from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf

_LAUNCHERS = "hydra_plugins.hrl_trpo_launcher.groups_launcher"


@dataclass
class GroupsLauncherConf:
    """``hydra/launcher=groups`` (the default of ``-m``): seed groups on joblib's loky pool."""

    _target_: str = f"{_LAUNCHERS}.GroupsLauncher"
    n_jobs: int = -1  # worker processes; -1: one per core
    group_size: int | None = None  # seeds per group; default: a family's seeds over n_jobs


@dataclass
class GroupsLocalConf(LocalQueueConf):
    """``hydra/launcher=groups_submitit_local``: a seed group per submitit task, here."""

    _target_: str = f"{_LAUNCHERS}.GroupsLocalLauncher"
    group_size: int | None = None  # seeds per task; default: a family's over array_parallelism


@dataclass
class GroupsSlurmConf(SlurmQueueConf):
    """``hydra/launcher=groups_slurm``: a seed group per Slurm array task."""

    _target_: str = f"{_LAUNCHERS}.GroupsSlurmLauncher"
    group_size: int | None = None  # seeds per task; default: a family's over array_parallelism


for _name, _node in (
    ("groups", GroupsLauncherConf),
    ("groups_submitit_local", GroupsLocalConf),
    ("groups_slurm", GroupsSlurmConf),
):
    ConfigStore.instance().store(
        group="hydra/launcher", name=_name, node=_node, provider="hrl_trpo"
    )
