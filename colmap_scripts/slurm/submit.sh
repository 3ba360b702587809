#!/usr/bin/env bash
# Sharded matching on Slurm: submits three jobs and prints their ids.
#   1. array  match_array.sbatch, tasks 0..N-1: shard K of N of `tiepoint match`
#             into SHARD_STORE/shard-K-of-N/ (the database is not touched)
#   2. merge  merge.sbatch after every task succeeded (--dependency=afterok:ARRAY):
#             `tiepoint merge_shards --require_complete` writes DATABASE in one
#             transaction; it then holds what one `tiepoint match` run writes
#   3. map    map.sbatch after the merge: colmap_scripts/pipeline.sh --from_database
#             (`colmap mapper` with pipeline.sh's options, `tiepoint refine` of the
#             largest model) into WORKSPACE
# A failed job cancels the jobs after it (--kill-on-invalid-dep=yes).
#
# Usage: colmap_scripts/slurm/submit.sh --shards N --database_path DB --image_path IMAGES
#            --shard_store DIR [options] [-- MATCH ARGS...]
#   MATCH ARGS            `tiepoint match` options, given to every shard and to the merge
# Options:
#   --cpus_per_task C     CPUs of each array task (sbatch --cpus-per-task; default 1)
#   --mem M               memory of each array task (sbatch --mem, e.g. 8G; default:
#                         the cluster's)
#   --max_running P       at most P tasks at once (--array=0-(N-1)%P)
#   --tasks LIST          submit only these array indices, e.g. 2 or 1,3 (rerunning
#                         failed shards: the tasks get SHARD_COUNT=N, see
#                         match_array.sbatch; a shard skips pairs its store holds),
#                         then the merge and the map as usual
#   --workspace_path W    the map job's workspace (default DB without its extension,
#                         plus -map: db.db -> db-map/)
#   --map_cpus_per_task C, --map_mem M   resources of the map job (default 1, the
#                         cluster's)
#   --mapper NAME         pipeline.sh --mapper (colmap, pycolmap, pycolmap-global)
#   --no_map              submit only the array and the merge (two ids printed)
#   --log_dir DIR         the jobs' logs (default SHARD_STORE-logs beside the store):
#                         match-ARRAY_K.out, merge-ID.out, map-ID.out
#   --sbatch OPTION       one more sbatch option for all jobs (repeat it), e.g.
#                         --sbatch --partition=cpu --sbatch --time=04:00:00
#   --wait                wait until the last job has ended, then print each job's
#                         state and exit code on stderr
#   --poll_seconds S      how often --wait asks scontrol (default 10)
#   --timeout S           with --wait: give up after S seconds (exit 3; jobs left as
#                         they are)
#   -h, --help            this text.
# Output (stdout), one line per job: `array ID`, `merge ID`, `map ID`.
# Environment:
#   TIEPOINT      tiepoint binary the jobs run (default: `tiepoint` on PATH, else
#                 target/release/tiepoint of this checkout); resolved here to an
#                 absolute path, which must be valid on the compute nodes too
#   SLURM_CONF    as for any Slurm command (the local test cluster:
#                 eval "$(colmap_scripts/slurm/local_cluster.sh env)")
# All paths are made absolute here; the nodes must see the same files (shared storage).
# Exit codes: 0 submitted (with --wait: every job completed with exit 0); 1 with
# --wait: a job failed, was cancelled or is not known to scontrol any more; 2 usage
# error or a submission failed (jobs already submitted are cancelled); 3 --timeout.
set -euo pipefail

name=submit.sh
usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}
fail() {
    echo "$name: $*" >&2
    exit 2
}
need_value() {
    [[ $2 -ge 2 ]] || fail "$1 needs a value"
}

shards="" database="" images="" store="" cpus=1 mem="" max_running="" tasks=""
workspace="" map_cpus=1 map_mem="" mapper="" no_map=0 log_dir="" wait=0 poll=10 wait_timeout=0
sbatch_extra=()
match_args=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --shards) need_value "$1" $# && shards=$2 && shift 2 ;;
        --database_path) need_value "$1" $# && database=$2 && shift 2 ;;
        --image_path) need_value "$1" $# && images=$2 && shift 2 ;;
        --shard_store) need_value "$1" $# && store=$2 && shift 2 ;;
        --cpus_per_task) need_value "$1" $# && cpus=$2 && shift 2 ;;
        --mem) need_value "$1" $# && mem=$2 && shift 2 ;;
        --max_running) need_value "$1" $# && max_running=$2 && shift 2 ;;
        --tasks) need_value "$1" $# && tasks=$2 && shift 2 ;;
        --workspace_path) need_value "$1" $# && workspace=$2 && shift 2 ;;
        --map_cpus_per_task) need_value "$1" $# && map_cpus=$2 && shift 2 ;;
        --map_mem) need_value "$1" $# && map_mem=$2 && shift 2 ;;
        --mapper) need_value "$1" $# && mapper=$2 && shift 2 ;;
        --no_map) no_map=1 && shift ;;
        --log_dir) need_value "$1" $# && log_dir=$2 && shift 2 ;;
        --sbatch) need_value "$1" $# && sbatch_extra+=("$2") && shift 2 ;;
        --wait) wait=1 && shift ;;
        --poll_seconds) need_value "$1" $# && poll=$2 && shift 2 ;;
        --timeout) need_value "$1" $# && wait_timeout=$2 && shift 2 ;;
        --)
            shift
            match_args=("$@")
            break
            ;;
        *) fail "unknown option $1 (match options go after --; --help)" ;;
    esac
done

[[ -n $shards && -n $database && -n $images && -n $store ]] ||
    fail "--shards, --database_path, --image_path and --shard_store are required (--help)"
[[ $shards =~ ^[1-9][0-9]*$ ]] || fail "--shards must be a positive count, not '$shards'"
[[ $cpus =~ ^[1-9][0-9]*$ ]] || fail "--cpus_per_task must be a positive count, not '$cpus'"
[[ $map_cpus =~ ^[1-9][0-9]*$ ]] || fail "--map_cpus_per_task must be a positive count, not '$map_cpus'"
[[ -z $max_running || $max_running =~ ^[1-9][0-9]*$ ]] || fail "--max_running must be a positive count, not '$max_running'"
[[ $poll =~ ^[1-9][0-9]*$ ]] || fail "--poll_seconds must be whole seconds, not '$poll'"
[[ $wait_timeout =~ ^[0-9]+$ ]] || fail "--timeout must be whole seconds, not '$wait_timeout'"
if [[ -n $tasks ]]; then
    [[ $tasks =~ ^[0-9]+(,[0-9]+)*$ ]] || fail "--tasks must be array indices separated by commas (e.g. 2 or 1,3), not '$tasks'"
    IFS=, read -r -a task_list <<<"$tasks"
    for k in "${task_list[@]}"; do
        ((10#$k < shards)) || fail "--tasks: index $k is not below --shards $shards (shards are 0..$((shards - 1)))"
    done
else
    task_list=()
    for ((k = 0; k < shards; k++)); do task_list+=("$k"); done
fi
[[ -d $images ]] || fail "image folder $images does not exist"
command -v sbatch >/dev/null 2>&1 ||
    fail "sbatch not found: install Slurm's client (bash colmap_scripts/setup.sh installs slurm-wlm), or for a local test cluster run colmap_scripts/slurm/local_cluster.sh start"

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
database=$(realpath -m "$database")
images=$(realpath "$images")
store=$(realpath -m "$store")
log_dir=$(realpath -m "${log_dir:-$store-logs}")
if [[ -z $workspace ]]; then
    workspace=${database%.*}-map
fi
workspace=$(realpath -m "$workspace")
if [[ -z ${TIEPOINT:-} ]]; then
    TIEPOINT=$(command -v tiepoint || echo "$repo/target/release/tiepoint")
fi
[[ -x $TIEPOINT ]] || fail "tiepoint binary $TIEPOINT not found (cargo build --release, or set TIEPOINT)"
TIEPOINT=$(realpath "$TIEPOINT")
mkdir -p "$log_dir" "$store"

# The jobs get this environment (--export=ALL): the binary and the checkout.
export TIEPOINT TIEPOINT_REPO=$repo
if [[ -n $tasks ]]; then
    export SHARD_COUNT=$shards
else
    # --shard auto reads the array itself; a SHARD_COUNT left in this shell must not.
    unset SHARD_COUNT SHARD_INDEX
fi

submitted=()
# Sets job_id (no subshell: the list of submitted jobs must survive).
submit() {
    local out
    if ! out=$(sbatch --parsable --export=ALL "${sbatch_extra[@]}" "$@"); then
        if [[ ${#submitted[@]} -gt 0 ]]; then
            scancel "${submitted[@]}" 2>/dev/null || true
            echo "$name: cancelled the jobs already submitted: ${submitted[*]}" >&2
        fi
        fail "sbatch $* failed"
    fi
    # --parsable prints ID or ID;CLUSTER.
    job_id=${out%%;*}
    submitted+=("$job_id")
}

array_spec=$(IFS=,; echo "${task_list[*]}")
if [[ -z $tasks ]]; then
    array_spec=0-$((shards - 1))
fi
[[ -n $max_running ]] && array_spec+=%$max_running
array_opts=(--array="$array_spec" --cpus-per-task="$cpus" --output="$log_dir/match-%A_%a.out")
[[ -n $mem ]] && array_opts+=(--mem="$mem")
submit "${array_opts[@]}" "$here/match_array.sbatch" \
    "$database" "$images" "$store" "${match_args[@]}"
array_id=$job_id
echo "array $array_id"
submit --dependency=afterok:"$array_id" --kill-on-invalid-dep=yes \
    --output="$log_dir/merge-%j.out" "$here/merge.sbatch" \
    "$database" "$images" "$store" "${match_args[@]}"
merge_id=$job_id
echo "merge $merge_id"
map_id=""
if ((no_map == 0)); then
    map_opts=(--dependency=afterok:"$merge_id" --kill-on-invalid-dep=yes
        --cpus-per-task="$map_cpus" --output="$log_dir/map-%j.out")
    [[ -n $map_mem ]] && map_opts+=(--mem="$map_mem")
    pipeline_opts=()
    [[ -n $mapper ]] && pipeline_opts=(--mapper "$mapper")
    submit "${map_opts[@]}" "$here/map.sbatch" \
        "$database" "$images" "$workspace" "${pipeline_opts[@]}"
    map_id=$job_id
    echo "map $map_id"
fi
echo "$name: logs in $log_dir" >&2
((wait)) || exit 0

# --- waiting (scontrol only: no accounting database needed) --------------------------
field() {
    # FIELD=VALUE of one `scontrol --oneliner` line (empty when absent).
    { grep -oE "(^| )$1=[^ ]*" <<<"$2" || true; } | head -n 1 | sed "s/^ *$1=//"
}
ended() {
    # STATE REASON: the job will not run (any more).
    case "$1" in
        COMPLETED | FAILED | CANCELLED | TIMEOUT | NODE_FAIL | OUT_OF_MEMORY | PREEMPTED | BOOT_FAIL | DEADLINE) return 0 ;;
    esac
    # Where --kill-on-invalid-dep is not honoured, a job waits on a failed one forever.
    [[ $1 == PENDING && $2 == DependencyNeverSatisfied ]]
}
# Every record of every submitted job (array tasks included) has ended: 0; 1 some
# runs or waits; 2 scontrol answered nothing for a job.
all_ended() {
    local id out line
    for id in "${submitted[@]}"; do
        out=$(scontrol --oneliner show job "$id" 2>/dev/null) || return 2
        while read -r line; do
            [[ -n $line ]] || continue
            ended "$(field JobState "$line")" "$(field Reason "$line")" || return 1
        done <<<"$out"
    done
    return 0
}
# Not "the last job ended": a failed task cancels the merge at once while other tasks
# still run.
start=$SECONDS
misses=0
while true; do
    rc=0
    all_ended || rc=$?
    ((rc == 0)) && break
    if ((rc == 2)); then
        misses=$((misses + 1))
        # A controller busy for a moment is retried; three polls without an answer
        # mean the job is gone (ended longer ago than the cluster's MinJobAge).
        ((misses >= 3)) && break
    else
        misses=0
    fi
    if ((wait_timeout > 0 && SECONDS - start >= wait_timeout)); then
        echo "$name: gave up waiting after $wait_timeout s (jobs left as they are: ${submitted[*]})" >&2
        exit 3
    fi
    sleep "$poll"
done

ok=1
report() {
    # LABEL LINE: prints the job's state; clears ok unless it completed with exit 0.
    local label=$1 line=$2 state code reason
    state=$(field JobState "$line")
    code=$(field ExitCode "$line")
    reason=$(field Reason "$line")
    [[ $reason == None ]] && reason=""
    echo "$name: $label: $state, exit $code${reason:+, reason $reason}" >&2
    [[ $state == COMPLETED && $code == 0:0 ]] || ok=0
}
# A task cancelled while pending leaves no record of its own: count what is seen.
declare -A seen=()
while read -r line; do
    [[ -n $line ]] || continue
    task=$(field ArrayTaskId "$line")
    # Tasks that never started share one record (ArrayTaskId=1-3 or 1,3).
    if [[ ! $task =~ ^[0-9]+$ ]]; then
        echo "$name: array $array_id tasks $task: $(field JobState "$line"), never started" >&2
        ok=0
        continue
    fi
    seen[$task]=1
    report "array ${array_id}_$task" "$line"
# In task order (scontrol lists the newest first).
done < <(scontrol --oneliner show job "$array_id" 2>/dev/null |
    awk '{ t = $0; sub(/.*ArrayTaskId=/, "", t); sub(/ .*/, "", t); print t + 0 "\t" $0 }' |
    sort -n -k1,1 | cut -f2- || true)
for k in "${task_list[@]}"; do
    if [[ -z ${seen[$((10#$k))]:-} ]]; then
        echo "$name: array ${array_id}_$k: no record (cancelled before it started, or purged)" >&2
        ok=0
    fi
done
for job in "merge $merge_id" ${map_id:+"map $map_id"}; do
    read -r label id <<<"$job"
    if line=$(scontrol --oneliner show job "$id" 2>/dev/null); then
        report "$label $id" "$line"
    else
        echo "$name: $label $id: no record" >&2
        ok=0
    fi
done
if ((ok)); then
    echo "$name: every job completed" >&2
    exit 0
fi
echo "$name: not every job completed; logs in $log_dir" >&2
exit 1
