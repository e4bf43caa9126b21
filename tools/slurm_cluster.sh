#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for tests/test_slurm_cluster.py (and for trying
# hydra/launcher=slurm by hand): Debian's slurm-wlm and munge, one partition "debug" holding this
# host with all its CPUs and memory, no accounting database.
#
#   tools/slurm_cluster.sh          install what is missing (apt-get), configure, start munged,
#                                   slurmctld and slurmd, wait until the node is idle, print one line
#   tools/slurm_cluster.sh --stop   stop the three daemons (by their pid files)
#
# Idempotent: a running cluster with an unchanged configuration is left running. Needs root.
# Settings for a container without systemd or a writable cgroup hierarchy: proctrack/linuxproc
# (processes tracked by parentage), task/none, cgroup/v1 in cgroup.conf. It writes
# /etc/slurm/slurm.conf and cgroup.conf, and refuses to replace ones it did not write.
# SLURM_UP_TIMEOUT (seconds, default 120) bounds the wait for the node to be idle.
set -euo pipefail

MARK="# written by hrl_trpo's tools/slurm_cluster.sh"
CONF_DIR=/etc/slurm
SPOOL=/var/spool/slurm
LOGS=/var/log/slurm
RUN=/run/slurm
TIMEOUT="${SLURM_UP_TIMEOUT:-120}"

say() { echo "slurm_cluster: $*"; }
die() { echo "slurm_cluster: error: $*" >&2; exit 1; }

alive() { [[ -s "$1" ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

stop_pid() {  # stop_pid NAME PIDFILE: TERM the daemon of that pid file, wait up to 10 s
    local pid
    alive "$2" || return 0
    pid="$(cat "$2")"
    kill "$pid"
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || { say "stopped $1"; return 0; }; sleep 0.2; done
    die "$1 (pid $pid) did not stop"
}

stop() {
    stop_pid slurmd "$RUN/slurmd.pid"
    stop_pid slurmctld "$RUN/slurmctld.pid"
    stop_pid munged /run/munge/munged.pid
}

install_packages() {
    command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch \
        >/dev/null && command -v munged >/dev/null && return 0
    say "installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends slurm-wlm munge >/dev/null
}

write_if_changed() {  # write_if_changed FILE TEXT: 0 if FILE changed, 1 if it already held TEXT
    local file="$1" text="$2"
    if [[ -e "$file" ]] && ! grep -qF "$MARK" "$file"; then
        die "$file exists and was not written by this script; not replacing it"
    fi
    [[ -e "$file" ]] && [[ "$(cat "$file")" == "$text" ]] && return 1
    printf '%s\n' "$text" >"$file"
}

configure() {  # 0 if a configuration file changed
    local host node changed=1
    host="$(hostname -s)"
    # this host's CPUs, sockets, cores, threads and memory, as slurmd itself measures them
    node="$(slurmd -C | head -n 1 | sed "s/^NodeName=[^ ]*/NodeName=$host NodeAddr=127.0.0.1/")"
    mkdir -p "$CONF_DIR" "$SPOOL/ctld" "$SPOOL/d" "$LOGS" "$RUN"
    write_if_changed "$CONF_DIR/slurm.conf" "$MARK
ClusterName=hrl-trpo-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$SPOOL/ctld
SlurmdSpoolDir=$SPOOL/d
SlurmctldPidFile=$RUN/slurmctld.pid
SlurmdPidFile=$RUN/slurmd.pid
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
KillWait=5
MinJobAge=600
$node State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP" && changed=0
    write_if_changed "$CONF_DIR/cgroup.conf" "$MARK
CgroupPlugin=cgroup/v1" && changed=0
    return $changed
}

start_munge() {
    install -d -o munge -g munge -m 0755 /run/munge
    [[ -s /etc/munge/munge.key ]] || {
        dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null
        chown munge:munge /etc/munge/munge.key
        chmod 0400 /etc/munge/munge.key
    }
    alive /run/munge/munged.pid || runuser -u munge -- /usr/sbin/munged
    for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && return 0; sleep 0.2; done
    die "munged does not answer (see /var/log/munge/munged.log)"
}

wait_idle() {  # until the one node is idle (resumed if Slurm holds it down), at most TIMEOUT s
    local host state end=$((SECONDS + TIMEOUT))
    host="$(hostname -s)"
    while ((SECONDS < end)); do
        state="$(sinfo -h -n "$host" -o %T 2>/dev/null || true)"
        case "$state" in
            idle) return 0 ;;
            down* | drain*) scontrol update NodeName="$host" State=RESUME 2>/dev/null || true ;;
        esac
        sleep 1
    done
    die "node $host is '${state:-not known to slurmctld}' after ${TIMEOUT}s (see $LOGS/)"
}

main() {
    [[ "$(id -u)" == 0 ]] || die "needs root (it installs packages and starts daemons)"
    if [[ "${1:-}" == "--stop" ]]; then stop; return 0; fi
    [[ $# == 0 ]] || die "unknown argument '$1' (usage: $0 [--stop])"
    install_packages
    if configure; then  # a changed configuration: start the Slurm daemons afresh
        stop_pid slurmd "$RUN/slurmd.pid"
        stop_pid slurmctld "$RUN/slurmctld.pid"
    fi
    start_munge
    alive "$RUN/slurmctld.pid" || slurmctld
    alive "$RUN/slurmd.pid" || slurmd
    wait_idle
    say "up: $(sinfo -h -o '%P %D node %N %C CPUs (allocated/idle/other/total) %T')"
}

main "$@"
