#!/usr/bin/env bash
# An on-premise Ray cluster for labyrinth-dagger, by hand (deploy/cluster.yaml does the same with `ray up`).
#
#   deploy/cluster.sh head   [--num-cpus N]           # on the head: Ray head (token auth on) + the Zenoh router (TLS)
#   deploy/cluster.sh worker HEAD_IP [--num-cpus N]   # on every other machine: join the head
#   deploy/cluster.sh label  STATES DIR [FLAGS...]    # on the head: `labyrinth label` on the whole cluster
#   deploy/cluster.sh dagger [FLAGS...]               # on the head: online DAgger, its labeller pool on the cluster
#   deploy/cluster.sh status                          # nodes and CPUs (`ray status`)
#   deploy/cluster.sh stop                            # on any node: stop what this script started there
#
# Token authentication is on (RAY_AUTH_MODE=token), as Ray recommends on a shared network:
# `head` makes the token (~/.ray/auth_token, `ray get-auth-token --generate`); copy that file to
# each worker before `worker` (scp HEAD:~/.ray/auth_token ~/.ray/), or export RAY_AUTH_TOKEN there.
# The token is a shared secret, not encryption: keep the cluster on a trusted network.
#
# The Zenoh router admits only the roles: `head` makes the cluster's certificates once
# (`labyrinth certs`, into $CERTS) and the router listens on tls/ with mutual TLS and the roles'
# access control; `label` and `dagger` connect with them (LABYRINTH_CERTS). To watch from
# another machine, copy ca.pem, monitor.pem and monitor.key from $CERTS there and run
# `labyrinth monitor --connect tls/HEAD_IP:7447 --certs DIR`.
#
# Environment: LABYRINTH (the project checkout, default: this script's), RAY_PORT (6379),
# ZENOH_PORT (7447), DASHBOARD_PORT (8265), RUN_ID (the metrics' run id for `labyrinth monitor`,
# default: offline), CERTS (the certificates' folder, default: ~/.local/state/labyrinth-cluster/certs).
set -euo pipefail

HERE=$(cd "$(dirname "$0")/.." && pwd)
LABYRINTH=${LABYRINTH:-$HERE}
VENV=$LABYRINTH/.venv/bin
RAY_PORT=${RAY_PORT:-6379}
ZENOH_PORT=${ZENOH_PORT:-7447}
DASHBOARD_PORT=${DASHBOARD_PORT:-8265}
RUN_ID=${RUN_ID:-offline}
STATE=${XDG_STATE_HOME:-$HOME/.local/state}/labyrinth-cluster
CERTS=${CERTS:-$STATE/certs}
export RAY_AUTH_MODE=token
# The expert workers at normal priority (Ray nices workers to 15 by default; on a node that runs the
# learner or the actor too, they would get only what those leave).
export RAY_worker_niceness=${RAY_worker_niceness:-0}

die() { echo "cluster.sh: $*" >&2; exit 2; }
need_venv() { [ -x "$VENV/labyrinth" ] || die "no $VENV/labyrinth; run bash deploy/setup.sh in $LABYRINTH first"; }
cpus() { [ "${1:-}" = "--num-cpus" ] && [ -n "${2:-}" ] && echo "$2" || nproc; }
head_ip() { cat "$STATE/head_ip" 2>/dev/null || hostname -I | awk '{print $1}'; }

cmd=${1:-}; shift || true
case "$cmd" in
head)
    need_venv
    mkdir -p "$STATE"
    n=$(cpus "$@")
    "$VENV/ray" get-auth-token --generate > /dev/null   # ~/.ray/auth_token, made once
    ip=$(hostname -I | awk '{print $1}')
    echo "$ip" > "$STATE/head_ip"
    "$VENV/ray" start --head --port="$RAY_PORT" --num-cpus="$n" \
        --dashboard-host=0.0.0.0 --dashboard-port="$DASHBOARD_PORT"
    # The router's certificate names the address the roles connect to: made once, for this address.
    [ -s "$CERTS/ca.pem" ] || "$VENV/labyrinth" certs --out "$CERTS" --host "$ip" --host "$(hostname)" > /dev/null
    nohup "$VENV/labyrinth" router --listen "tls/0.0.0.0:$ZENOH_PORT" --certs "$CERTS" > "$STATE/router.log" 2>&1 &
    echo $! > "$STATE/router.pid"
    echo "head $ip: Ray on :$RAY_PORT with $n CPUs (token auth on), dashboard http://$ip:$DASHBOARD_PORT,"
    echo "Zenoh router on tls/$ip:$ZENOH_PORT, mutual TLS with $CERTS (log $STATE/router.log)."
    echo "On each worker: scp $ip:~/.ray/auth_token ~/.ray/ && deploy/cluster.sh worker $ip"
    ;;
worker)
    need_venv
    ip=${1:-}; [ -n "$ip" ] || die "worker needs the head's address: deploy/cluster.sh worker HEAD_IP [--num-cpus N]"
    shift
    [ -n "${RAY_AUTH_TOKEN:-}" ] || [ -s "$HOME/.ray/auth_token" ] || \
        die "no Ray token here; copy it from the head (scp $ip:~/.ray/auth_token ~/.ray/) or export RAY_AUTH_TOKEN"
    "$VENV/ray" start --address="$ip:$RAY_PORT" --num-cpus="$(cpus "$@")"
    ;;
label)
    need_venv
    [ $# -ge 2 ] || die "label needs STATES DIR: deploy/cluster.sh label runs/brio.states data/offline [FLAGS...]"
    states=$1; out=$2; shift 2
    LABYRINTH_CERTS=$CERTS exec "$VENV/labyrinth" label --states "$states" --out "$out" \
        --ray-address "$(head_ip):$RAY_PORT" --run-id "$RUN_ID" --connect "tls/$(head_ip):$ZENOH_PORT" "$@"
    ;;
dagger)
    need_venv
    # dagger's labeller service joins the cluster through RAY_ADDRESS (deploy/ray_pool.py: init_ray); its roles
    # inherit LABYRINTH_CERTS and show their own role's certificate, dagger's own session the dagger's.
    LABYRINTH_CERTS=$CERTS LABYRINTH_IDENTITY=dagger RAY_ADDRESS="$(head_ip):$RAY_PORT" \
        exec "$VENV/labyrinth" dagger --connect "tls/$(head_ip):$ZENOH_PORT" "$@"
    ;;
status)
    exec "$VENV/ray" status --address="$(head_ip):$RAY_PORT"
    ;;
stop)
    if [ -s "$STATE/router.pid" ]; then
        kill "$(cat "$STATE/router.pid")" 2>/dev/null || true
        rm -f "$STATE/router.pid"
    fi
    "$VENV/ray" stop
    ;;
*)
    sed -n '2,24p' "$0" | sed 's/^# \{0,1\}//'
    [ -z "$cmd" ] || [ "$cmd" = "help" ] || exit 2
    ;;
esac
