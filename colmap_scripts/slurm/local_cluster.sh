#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for trying the Slurm scripts and for
# tests: munged, slurmctld and slurmd (Debian 12's Slurm 22.05), all run as root, with
# every file they use in one state folder. Nothing outside that folder is changed: the
# system's /etc/slurm, /etc/munge and /run/munge are not used.
#
# Usage: colmap_scripts/slurm/local_cluster.sh start|stop|status|env
#   start   writes the state folder (slurm.conf, a munge key made once), starts the
#           daemons that are not running yet and waits until `sinfo` shows the node
#           idle. Already running: says so and exits 0.
#   stop    cancels the cluster's jobs, stops the daemons that start started (by
#           their pid files) and waits for them to exit. Nothing running: exits 0.
#   status  prints each daemon's state and `sinfo`; exit 0 when all three run and the
#           controller answers, 1 otherwise.
#   env     prints the line that points the Slurm commands at this cluster:
#               eval "$(colmap_scripts/slurm/local_cluster.sh env)"
#           which is `export SLURM_CONF=$TIEPOINT_SLURM_DIR/slurm.conf`. sbatch,
#           squeue, scontrol, scancel and sinfo need it; without it they read
#           /etc/slurm/slurm.conf.
#   -h, --help  this text.
# Environment:
#   TIEPOINT_SLURM_DIR      the state folder (default /tmp/tiepoint-slurm): slurm.conf,
#                           munge/ (key, socket, log), state/, spool/, log/, run/
#   TIEPOINT_SLURM_PORT     slurmctld's port; slurmd uses the next one (default: the
#                           first pair from 6817 on that nothing listens on)
#   TIEPOINT_SLURM_TIMEOUT  seconds start waits for the node and stop for the daemons
#                           (default 60)
#   TIEPOINT_SLURM_CPUS     the node's CPU count (default nproc); more than nproc lets
#                           that many one-CPU tasks run at once on a small machine
#                           (read when the cluster starts)
# The node is this machine: CPUs = nproc, RealMemory = 90 % of MemTotal. Cores are the
# consumable resource (select/cons_tres, CR_Core) and memory is not, so array tasks
# with --cpus-per-task=1 share the node up to one per CPU.
# Exit codes: 0 done; 1 status: not running; 2 failed (the message names the log).
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}
die() {
    echo "local_cluster.sh: $*" >&2
    exit 2
}

if [[ $# -ne 1 ]]; then
    echo "usage: colmap_scripts/slurm/local_cluster.sh start|stop|status|env (--help)" >&2
    exit 2
fi
action=$1
case "$action" in
    -h | --help)
        usage
        exit 0
        ;;
    start | stop | status | env) ;;
    *)
        echo "local_cluster.sh: unknown action '$action' (start, stop, status or env)" >&2
        exit 2
        ;;
esac

dir=${TIEPOINT_SLURM_DIR:-/tmp/tiepoint-slurm}
# Absolute: the daemons change their working folder.
dir=$(realpath -m "$dir")
conf=$dir/slurm.conf
port=${TIEPOINT_SLURM_PORT:-}
wait_s=${TIEPOINT_SLURM_TIMEOUT:-60}
[[ -z $port || $port =~ ^[0-9]+$ ]] || die "TIEPOINT_SLURM_PORT must be a port number, not '$port'"
[[ $wait_s =~ ^[0-9]+$ ]] || die "TIEPOINT_SLURM_TIMEOUT must be whole seconds, not '$wait_s'"
node=$(hostname -s)
munge_socket=$dir/munge/munge.socket.2
# munged and slurmd make Unix sockets in the folder, whose paths may not exceed 107 bytes.
if ((${#dir} > 70)); then
    die "the state folder $dir is longer than 70 characters (Unix socket paths in it would be too long); set TIEPOINT_SLURM_DIR to a shorter one"
fi
export SLURM_CONF=$conf

if [[ $action == env ]]; then
    printf 'export SLURM_CONF=%q\n' "$conf"
    exit 0
fi
mkdir -p "$dir"

for program in munged mungekey slurmctld slurmd sinfo scancel squeue flock; do
    if ! command -v "$program" >/dev/null 2>&1; then
        die "$program not found: install the Slurm and munge packages with 'bash colmap_scripts/setup.sh' (Debian: slurm-wlm, munge)"
    fi
done

# pid of a daemon from its pid file when that process is alive and is that program
# (a stale file whose number was reused by another process does not count).
live_pid() {
    local pid_file=$1 program=$2 pid
    [[ -s $pid_file ]] || return 1
    pid=$(tr -dc '0-9' <"$pid_file")
    [[ -n $pid ]] || return 1
    [[ -r /proc/$pid/comm && $(cat "/proc/$pid/comm") == "$program" ]] || return 1
    echo "$pid"
}

# The three daemons in start order: name, pid file.
daemons=(
    "munged $dir/munge/munged.pid"
    "slurmctld $dir/run/slurmctld.pid"
    "slurmd $dir/run/slurmd.pid"
)

# A controller that is not up makes sinfo retry for its MessageTimeout: bounded here.
node_state() {
    timeout 5 sinfo --noheader --nodes="$node" --format=%T 2>/dev/null | head -n 1
}

logs_hint() {
    echo "logs: $dir/munge/munged.log $dir/log/slurmctld.log $dir/log/slurmd.log"
}

# Whether something listens on 127.0.0.1:PORT.
port_in_use() {
    (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null
}

# TIEPOINT_SLURM_PORT, else the first pair from 6817 on with neither port in use, so
# that two test clusters (two state folders) can run side by side.
choose_port() {
    if [[ -n $port ]]; then
        return 0
    fi
    local p
    for ((p = 6817; p < 6917; p += 2)); do
        if ! port_in_use "$p" && ! port_in_use $((p + 1)); then
            port=$p
            return 0
        fi
    done
    die "no free port pair in 6817..6916 for slurmctld and slurmd; set TIEPOINT_SLURM_PORT"
}

write_conf() {
    local cpus mem_kb real_memory
    choose_port
    cpus=${TIEPOINT_SLURM_CPUS:-$(nproc)}
    [[ $cpus =~ ^[1-9][0-9]*$ ]] || die "TIEPOINT_SLURM_CPUS must be a CPU count, not '$cpus'"
    mem_kb=$(awk '/^MemTotal:/ { print $2; exit }' /proc/meminfo)
    # Below the total, so that slurmd never finds less memory than configured.
    real_memory=$((mem_kb * 9 / 10 / 1024))
    mkdir -p "$dir/state" "$dir/spool" "$dir/log" "$dir/run"
    cat >"$conf.partial" <<EOF
# Written by colmap_scripts/slurm/local_cluster.sh: a single-node test cluster.
ClusterName=tiepoint
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$munge_socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
# No cgroups (containers often have none to give): plain process tracking.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
# Cores are allocated, memory is not: tasks share the node one per CPU.
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MailProg=/bin/true
# Ended jobs stay visible to scontrol for an hour (submit.sh --wait reads them there).
MinJobAge=3600
KillWait=5
# The configured node is what counts, not what slurmd detects (containers differ).
SlurmdParameters=config_overrides
NodeName=$node NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$real_memory State=UNKNOWN
# "default" is a reserved partition name (it sets defaults): the partition is "local".
PartitionName=local Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
    mv -f "$conf.partial" "$conf"
}

start_munged() {
    mkdir -p "$dir/munge"
    # munged refuses a key or socket folder that others can write.
    chmod 0755 "$dir/munge"
    if [[ ! -s $dir/munge/munge.key ]]; then
        mungekey --create --keyfile="$dir/munge/munge.key.partial" --force
        chmod 0600 "$dir/munge/munge.key.partial"
        mv -f "$dir/munge/munge.key.partial" "$dir/munge/munge.key"
    fi
    rm -f "$munge_socket" "$munge_socket.lock"
    munged --socket="$munge_socket" --key-file="$dir/munge/munge.key" \
        --pid-file="$dir/munge/munged.pid" --log-file="$dir/munge/munged.log" \
        --seed-file="$dir/munge/munged.seed" 9>&- ||
        die "munged did not start; see $dir/munge/munged.log"
}

start_daemon() {
    local name=$1
    case "$name" in
        munged) start_munged ;;
        # -i: start even where the saved state cannot be read (a fresh test cluster).
        # 9>&-: a daemon that kept the lock's descriptor would hold the lock for good.
        slurmctld) slurmctld -f "$conf" -i 9>&- || die "slurmctld did not start; $(logs_hint)" ;;
        slurmd) slurmd -f "$conf" -N "$node" 9>&- || die "slurmd did not start; $(logs_hint)" ;;
    esac
}

wait_for_pid_file() {
    local pid_file=$1 name=$2 waited=0
    until live_pid "$pid_file" "$name" >/dev/null; do
        if ((waited >= wait_s * 10)); then
            die "$name wrote no live pid to $pid_file within $wait_s s; $(logs_hint)"
        fi
        sleep 0.1
        waited=$((waited + 1))
    done
}

do_start() {
    local running=0 entry name pid_file
    for entry in "${daemons[@]}"; do
        read -r name pid_file <<<"$entry"
        if live_pid "$pid_file" "$name" >/dev/null; then
            running=$((running + 1))
        fi
    done
    if ((running == ${#daemons[@]})) && [[ $(node_state || true) =~ ^(idle|mixed|allocated)$ ]]; then
        echo "local_cluster.sh: already running ($conf)"
        return 0
    fi
    # The configuration of running daemons is kept; a fresh start writes it anew.
    if ! live_pid "$dir/run/slurmctld.pid" slurmctld >/dev/null; then
        write_conf
    fi
    for entry in "${daemons[@]}"; do
        read -r name pid_file <<<"$entry"
        if ! live_pid "$pid_file" "$name" >/dev/null; then
            start_daemon "$name"
            wait_for_pid_file "$pid_file" "$name"
        fi
    done
    local deadline=$((SECONDS + wait_s)) state=""
    while true; do
        state=$(node_state || true)
        case "$state" in
            idle | mixed | allocated) break ;;
        esac
        for entry in "${daemons[@]}"; do
            read -r name pid_file <<<"$entry"
            if ! live_pid "$pid_file" "$name" >/dev/null; then
                die "$name exited while the node came up; $(logs_hint)"
            fi
        done
        if ((SECONDS >= deadline)); then
            die "node $node is '${state:-not reported}' after $wait_s s, not idle; $(logs_hint)"
        fi
        sleep 1
    done
    echo "local_cluster.sh: running, node $node $state ($(awk -F'CPUs=' '/^NodeName=/ { split($2, a, " "); print a[1] }' "$conf") CPUs); export SLURM_CONF=$conf"
}

do_stop() {
    local entry name pid_file pid stopped=0 i
    # Jobs first: their slurmstepd processes would outlive slurmd.
    if live_pid "$dir/run/slurmctld.pid" slurmctld >/dev/null; then
        local jobs
        jobs=$(timeout 5 squeue --noheader --format=%A 2>/dev/null || true)
        if [[ -n $jobs ]]; then
            # shellcheck disable=SC2086
            scancel --quiet $jobs 2>/dev/null || true
        fi
        local deadline=$((SECONDS + wait_s))
        while [[ -n $(timeout 5 squeue --noheader --format=%A 2>/dev/null || true) ]] && ((SECONDS < deadline)); do
            sleep 1
        done
    fi
    # Reverse start order: slurmd, slurmctld, munged (the others authenticate with it).
    for ((i = ${#daemons[@]} - 1; i >= 0; i--)); do
        read -r name pid_file <<<"${daemons[i]}"
        if pid=$(live_pid "$pid_file" "$name"); then
            kill -TERM "$pid" 2>/dev/null || true
            local waited=0
            while [[ -d /proc/$pid ]] && [[ $(cat "/proc/$pid/comm" 2>/dev/null) == "$name" ]]; do
                if ((waited >= wait_s * 10)); then
                    echo "local_cluster.sh: $name (pid $pid) did not exit within $wait_s s of SIGTERM; sending SIGKILL" >&2
                    kill -KILL "$pid" 2>/dev/null || true
                    sleep 0.5
                    break
                fi
                sleep 0.1
                waited=$((waited + 1))
            done
            stopped=$((stopped + 1))
        fi
        rm -f "$pid_file"
    done
    if ((stopped == 0)); then
        echo "local_cluster.sh: not running ($dir)"
    else
        echo "local_cluster.sh: stopped $stopped daemons ($dir)"
    fi
}

do_status() {
    local entry name pid_file pid all=0
    for entry in "${daemons[@]}"; do
        read -r name pid_file <<<"$entry"
        if pid=$(live_pid "$pid_file" "$name"); then
            echo "$name: running (pid $pid)"
        else
            echo "$name: not running"
            all=1
        fi
    done
    if ((all == 0)) && timeout 5 sinfo 2>/dev/null; then
        echo "SLURM_CONF=$conf"
        return 0
    fi
    return 1
}

# One start or stop at a time on one state folder.
exec 9>"$dir/.lock"
flock -w "$wait_s" 9 || die "another start or stop holds $dir/.lock for more than $wait_s s"
case "$action" in
    start) do_start ;;
    stop) do_stop ;;
    status) do_status ;;
esac
