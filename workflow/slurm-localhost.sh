#!/usr/bin/env bash
# A one-node Slurm cluster on this machine (Debian's slurm-wlm and munge, no systemd, no
# accounting database), the sharded workflow run through it (workflow/profiles/slurm: every
# job an sbatch submission), its result compared with a local run of the same workflow,
# then the cluster stopped. As root. `make test-slurm` runs it; docs/scale.md has its output.
#
#   workflow/slurm-localhost.sh MESH OUT_DIR [snakemake --config KEY=VALUE ...]
#
# Leaves OUT_DIR/local and OUT_DIR/slurm (each a whole workflow output) and
# OUT_DIR/squeue.txt (every job the cluster ran, `squeue -t all`).
set -euo pipefail

MESH=${1:?usage: $0 MESH OUT_DIR [KEY=VALUE ...]}
OUT=${2:?usage: $0 MESH OUT_DIR [KEY=VALUE ...]}
shift 2
SNAKEMAKE=${SNAKEMAKE:-.venv/bin/snakemake}
[ "$(id -u)" = 0 ] || { echo "slurm-localhost: needs root (it installs and starts slurmctld, slurmd and munged)" >&2; exit 2; }
[ -x "$SNAKEMAKE" ] || { echo "slurm-localhost: $SNAKEMAKE not found (make venv installs Snakemake)" >&2; exit 2; }
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
STATE=$OUT/slurm-state
mkdir -p "$STATE"/{spool,ctld,log}

if ! command -v slurmctld > /dev/null || ! command -v munged > /dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends slurm-wlm munge > "$STATE/log/apt.txt" 2>&1 \
        || { apt-get update > /dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends slurm-wlm munge > "$STATE/log/apt.txt" 2>&1; } \
        || { echo "slurm-localhost: apt-get install slurm-wlm munge failed (see $STATE/log/apt.txt)" >&2; exit 2; }
fi

PIDS=()
since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
alive() { # a PID that exists and is not a zombie (PID 1 may reap late here)
    [ -r "/proc/$1/stat" ] && [ "$(awk '{print $3}' "/proc/$1/stat")" != Z ]
}
stop() {
    # Stop by the PIDs this script started, newest first: slurmd, slurmctld, munged.
    for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
        kill "${PIDS[i]}" 2> /dev/null || true
        for _ in $(seq 50); do alive "${PIDS[i]}" || break; sleep 0.1; done
    done
}
trap stop EXIT

# munge: the key, its folders, the daemon as the munge user.
[ -f /etc/munge/munge.key ] || mungekey --create > /dev/null 2>&1 || /usr/sbin/create-munge-key -f > /dev/null
for d in /etc/munge /var/lib/munge /var/log/munge /run/munge; do
    mkdir -p "$d"; chown munge:munge "$d"
done
chown munge:munge /etc/munge/munge.key; chmod 400 /etc/munge/munge.key
if ! munge -n 2> /dev/null | unmunge > /dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged --force
    for _ in $(seq 50); do [ -s /run/munge/munged.pid ] && break; sleep 0.1; done
    PIDS+=("$(cat /run/munge/munged.pid)")
fi
munge -n | unmunge > /dev/null

HOST=$(hostname -s)
CPUS=$(nproc)
MEM_MB=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
mkdir -p /etc/slurm
cat > /etc/slurm/slurm.conf <<CONF
ClusterName=localhost
SlurmctldHost=$HOST(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MailProg=/bin/true
ReturnToService=2
MinJobAge=3600
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF

t0=$(date +%s.%N)
slurmctld
for _ in $(seq 100); do [ -s "$STATE/slurmctld.pid" ] && break; sleep 0.1; done
PIDS+=("$(cat "$STATE/slurmctld.pid")")
slurmd
for _ in $(seq 100); do [ -s "$STATE/slurmd.pid" ] && break; sleep 0.1; done
PIDS+=("$(cat "$STATE/slurmd.pid")")
for _ in $(seq 100); do
    state=$(sinfo -h -o %T 2> /dev/null || true)
    [ "$state" = idle ] && break
    case $state in down*|drain*) scontrol update NodeName="$HOST" State=RESUME 2> /dev/null || true ;; esac
    sleep 0.2
done
[ "$(sinfo -h -o %T)" = idle ] || { echo "slurm-localhost: the node did not come up: $(sinfo -h -o '%T %E')" >&2; exit 1; }
echo "slurm-localhost: cluster up in $(since "$t0") s ($CPUS CPUs, $MEM_MB MB)"

run() { # profile, output folder, then --config KEY=VALUE pairs
    local prof=$1 out=$2 t
    shift 2
    t=$(date +%s.%N)
    "$SNAKEMAKE" -s workflow/Snakefile --profile "workflow/profiles/$prof" \
        --config MESH="$MESH" OUT="$out" QUIET=1 "$@" > "$out.log" 2>&1 \
        || { tail -20 "$out.log" >&2; echo "slurm-localhost: the $prof run failed (log: $out.log)" >&2; return 1; }
    echo "slurm-localhost: $prof run $(since "$t") s"
}
run slurm "$OUT/slurm" "$@"
squeue -t all -o '%.6i %.9T %.8M %.4C %.8m %.40k' > "$OUT/squeue.txt"
cat "$OUT/squeue.txt"
run local "$OUT/local" "$@"

# The same workflow, the same bytes: every raster, mask and mesh (manifests and metrics
# hold paths and timings, so they are left out).
digest() {
    (cd "$1" && find regions -type f ! -name manifest.json ! -name metrics.json ! -name '*.json' -print0 \
        | sort -z | xargs -0 sha256sum)
}
if diff <(digest "$OUT/slurm") <(digest "$OUT/local") > "$OUT/diff.txt"; then
    echo "slurm-localhost: slurm and local results identical ($(digest "$OUT/local" | wc -l) files)"
else
    echo "slurm-localhost: slurm and local results differ: $OUT/diff.txt" >&2
    exit 1
fi
