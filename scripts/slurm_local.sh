#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for running and testing segbench's Slurm
# sweeps without a real cluster (README "Running on a cluster").
#
#   scripts/slurm_local.sh start    install the packages if needed, start munged, slurmctld, slurmd
#   scripts/slurm_local.sh status   whether each daemon runs, and `sinfo`
#   scripts/slurm_local.sh stop     stop the daemons and remove the state directory
#   scripts/slurm_local.sh env      print `export SLURM_CONF=...` (eval it to use sbatch & co)
#
# Everything (config, munge key and socket, Slurm state, spool, logs, pid files) lives in one
# directory, SLURM_LOCAL_DIR (default /tmp/segbench-slurm); `stop` removes it. Idempotent:
# `start` on a running cluster only checks it, `stop` on a stopped one does nothing. Every wait
# is bounded (SLURM_LOCAL_TIMEOUT seconds, default 60). Needs root (packages, daemons); no
# systemd is used. Facts this rests on (Debian 12, Slurm 22.05): munged refuses to run as
# root, so it runs as the munge user; `EnforcePartLimits=ALL` makes a job asking for more
# CPUs than the node has fail at submission instead of pending forever;
# `DependencyParameters=kill_invalid_depend` cancels a job whose `afterok` dependency failed
# instead of leaving it pending; `batch_sched_delay=0` cuts an array's start latency; there
# is no accounting database (`sacct` does not work; use `scontrol show job`).
set -euo pipefail

DIR=${SLURM_LOCAL_DIR:-/tmp/segbench-slurm}
TIMEOUT=${SLURM_LOCAL_TIMEOUT:-60}
CONF=$DIR/slurm.conf
SOCKET=$DIR/munge/munge.socket
PACKAGES="slurmctld slurmd slurm-client munge"

log() { echo "slurm_local: $*" >&2; }
die() { log "$*"; exit 1; }

# Waits up to TIMEOUT seconds for a command to succeed.
wait_for() {
  local what=$1
  shift
  local t0=$SECONDS
  until "$@" >/dev/null 2>&1; do
    if [ $((SECONDS - t0)) -ge "$TIMEOUT" ]; then
      die "timed out after ${TIMEOUT}s waiting for $what (logs in $DIR/log)"
    fi
    sleep 0.2
  done
}

pid_alive() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

install_packages() {
  local missing=""
  for b in slurmctld slurmd sbatch munged; do
    command -v "$b" >/dev/null 2>&1 || [ -x "/usr/sbin/$b" ] || missing=1
  done
  [ -z "$missing" ] && return 0
  [ "$(id -u)" -eq 0 ] || die "the Slurm packages ($PACKAGES) are missing and installing them needs root"
  command -v apt-get >/dev/null || die "the Slurm packages ($PACKAGES) are missing and this is not a Debian-like system"
  log "installing $PACKAGES"
  export DEBIAN_FRONTEND=noninteractive
  if ! apt-get install -y -q $PACKAGES >"$DIR/log/apt.log" 2>&1; then
    apt-get update -q >>"$DIR/log/apt.log" 2>&1 || true
    apt-get install -y -q $PACKAGES >>"$DIR/log/apt.log" 2>&1 ||
      die "could not install $PACKAGES (see $DIR/log/apt.log)"
  fi
}

write_conf() {
  local host node
  host=$(hostname -s)
  # The node line as slurmd measures it (CPUs, sockets, cores, memory), minus its uptime.
  node=$(/usr/sbin/slurmd -C | head -n 1)
  [ -n "$node" ] || die "slurmd -C printed no node line"
  cat >"$CONF.tmp" <<EOF
# Written by scripts/slurm_local.sh: a one-node cluster on $host.
ClusterName=segbench
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCKET
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MailProg=/bin/true
SchedulerType=sched/backfill
SchedulerParameters=batch_sched_delay=0
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
EnforcePartLimits=ALL
DependencyParameters=kill_invalid_depend
ReturnToService=2
KillWait=5
MinJobAge=300
$node
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
  mv "$CONF.tmp" "$CONF"
}

start_munge() {
  pid_alive "$DIR/munge/munged.pid" && return 0
  # The socket's directory must be searchable by every user (clients connect to it); the
  # key sits in a private subdirectory.
  install -d -m 0755 -o munge -g munge "$DIR/munge"
  install -d -m 0700 -o munge -g munge "$DIR/munge/key"
  # A key of our own (not /etc/munge's): the cluster is this directory and nothing else.
  if [ ! -s "$DIR/munge/key/munge.key" ]; then
    dd if=/dev/urandom of="$DIR/munge/key/munge.key" bs=1024 count=1 status=none
    chown munge:munge "$DIR/munge/key/munge.key"
    chmod 0400 "$DIR/munge/key/munge.key"
  fi
  runuser -u munge -- /usr/sbin/munged --key-file="$DIR/munge/key/munge.key" \
    --socket="$SOCKET" --pid-file="$DIR/munge/munged.pid" \
    --log-file="$DIR/munge/munged.log" --seed-file="$DIR/munge/munged.seed" \
    || die "munged did not start (see $DIR/munge/munged.log)"
  wait_for "munged's socket" test -S "$SOCKET"
}

start() {
  mkdir -p "$DIR/log" "$DIR/state" "$DIR/spool" "$DIR/run"
  chmod 0755 "$DIR"
  install_packages
  if pid_alive "$DIR/run/slurmctld.pid" && pid_alive "$DIR/run/slurmd.pid"; then
    log "already running ($CONF)"
    SLURM_CONF=$CONF wait_for "the node to be idle" sh -c "sinfo -h -o %t | grep -Eq '^(idle|mix|alloc)'"
    return 0
  fi
  [ "$(id -u)" -eq 0 ] || die "starting the daemons needs root"
  [ -f "$CONF" ] || write_conf
  start_munge
  export SLURM_CONF=$CONF
  pid_alive "$DIR/run/slurmctld.pid" || /usr/sbin/slurmctld -f "$CONF" ||
    die "slurmctld did not start (see $DIR/log/slurmctld.log)"
  wait_for "slurmctld" scontrol ping
  pid_alive "$DIR/run/slurmd.pid" || /usr/sbin/slurmd -f "$CONF" ||
    die "slurmd did not start (see $DIR/log/slurmd.log)"
  wait_for "the node to be idle" sh -c "sinfo -h -o %t | grep -Eq '^(idle|mix|alloc)'"
  log "running: export SLURM_CONF=$CONF"
}

stop_pid() {
  local f=$1 t0=$SECONDS pid
  pid_alive "$f" || return 0
  pid=$(cat "$f" 2>/dev/null) || return 0
  kill "$pid" 2>/dev/null || true
  while kill -0 "$pid" 2>/dev/null; do
    if [ $((SECONDS - t0)) -ge "$TIMEOUT" ]; then
      kill -9 "$pid" 2>/dev/null || true
      break
    fi
    sleep 0.2
  done
}

stop() {
  [ -d "$DIR" ] || { log "not running (no $DIR)"; return 0; }
  # Jobs first, so no step outlives the daemons.
  if pid_alive "$DIR/run/slurmctld.pid"; then
    SLURM_CONF=$CONF scancel --full --quiet --user "$(id -un)" 2>/dev/null || true
  fi
  stop_pid "$DIR/run/slurmd.pid"
  stop_pid "$DIR/run/slurmctld.pid"
  stop_pid "$DIR/munge/munged.pid"
  rm -rf "$DIR"
  log "stopped; removed $DIR"
}

status() {
  local rc=0
  for d in munge/munged slurmctld slurmd; do
    local f=$DIR/run/$d.pid
    [ "$d" = munge/munged ] && f=$DIR/munge/munged.pid
    if pid_alive "$f"; then echo "$(basename "$d"): running (pid $(cat "$f"))"; else echo "$(basename "$d"): stopped"; rc=1; fi
  done
  if [ $rc -eq 0 ]; then
    SLURM_CONF=$CONF sinfo
    echo "export SLURM_CONF=$CONF"
  fi
  return $rc
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  status) status ;;
  env) echo "export SLURM_CONF=$CONF" ;;
  *) sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
esac
