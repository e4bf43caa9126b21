"""Slurm job states from ``squeue`` for a cluster that keeps no accounting database
(``AccountingStorageType=accounting_storage/none``). submitit asks ``sacct``, which fails there
at every poll: it warns each time and never learns that a job ended without a result
(cancelled, killed, out of memory), so a sweep would wait for it for ever.

Hydra's plugin scan skips modules whose name starts with ``_``: submitit is imported only when
``groups_slurm`` launches.
"""

import getpass
import subprocess

from submitit.slurm.slurm import SlurmInfoWatcher, SlurmJob

NOT_ENDED = {
    "CONFIGURING": "RUNNING",
    "REQUEUE_FED": "REQUEUED",
    "REQUEUE_HOLD": "REQUEUED",
    "RESIZING": "RUNNING",
    "RESV_DEL_HOLD": "PENDING",
    "SIGNALING": "RUNNING",
    "STAGE_OUT": "COMPLETING",
    "STOPPED": "RUNNING",
    "SUSPENDED": "RUNNING",
}
"""Slurm's states of a job that has not ended which submitit's ``is_done`` does not list as
incomplete, each as the one of its list it stands for: a requeued task starting again
(``CONFIGURING``, seen on a loaded node) would otherwise read as ended without a result."""

GONE = "GONE"
"""The state of a job ``squeue`` no longer lists: it ended more than ``MinJobAge`` ago (submitit
reads the result it wrote, or reports that it wrote none)."""


def accounting_enabled() -> bool:
    """Whether this cluster stores job accounting (and so answers ``sacct``); true when
    ``scontrol`` does not say (submitit's own polling is then kept)."""
    try:
        out = subprocess.run(
            ["scontrol", "show", "config"], capture_output=True, text=True, timeout=60
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return True
    for line in out.splitlines():
        key, _, value = line.partition("=")
        if key.strip() == "AccountingStorageType":
            return value.strip() != "accounting_storage/none"
    return True


class QueueWatcher(SlurmInfoWatcher):
    """submitit's watcher with ``squeue`` in place of ``sacct``: one call lists this user's
    jobs, the array tasks one per line, ended ones among them while Slurm remembers them."""

    def _make_command(self) -> list[str] | None:
        if not self._registered - self._finished:
            return None
        user = f"--user={getpass.getuser()}"
        return ["squeue", "--noheader", "--array", "--states=all", user, "--format=%i|%T"]

    def read_info(self, string: bytes | str) -> dict[str, dict[str, str]]:
        """Each listed job's state; a watched job not listed is :data:`GONE` (only called with
        the output of a ``squeue`` that succeeded)."""
        text = string.decode() if isinstance(string, bytes) else string
        info = {}
        for line in text.splitlines():
            job_id, _, state = line.strip().partition("|")
            if job_id:
                info[job_id] = {"JobID": job_id, "State": NOT_ENDED.get(state, state)}
        for job_id in self._registered - self._finished - info.keys():
            info[job_id] = {"JobID": job_id, "State": GONE}
        return info


def watch_queue() -> None:
    """Slurm jobs watched through ``squeue`` where the cluster keeps no accounting."""
    if not isinstance(SlurmJob.watcher, QueueWatcher) and not accounting_enabled():
        SlurmJob.watcher = QueueWatcher(delay_s=SlurmJob.watcher._delay_s)
