# Ray cluster launcher config for an on-premise labyrinth-dagger cluster (`ray up deploy/cluster.yaml`).
#
# Fill in the machines' addresses and the SSH user, make the Ray token once on the machine you run
# `ray up` from (`RAY_AUTH_MODE=token ray get-auth-token --generate`: ~/.ray/auth_token), then:
#
#   ray up deploy/cluster.yaml                   # Ray on every machine (token auth on), TLS router on the head
#   ray attach deploy/cluster.yaml               # a shell on the head; there:
#   cd ~/labyrinth-dagger && deploy/cluster.sh label runs/brio.states data/offline
#   ray down deploy/cluster.yaml
#
# Every machine needs SSH access from here and the project checked out at ~/labyrinth-dagger
# (setup_commands installs its environment). deploy/cluster.sh does the same by hand.
cluster_name: labyrinth

provider:
  type: local
  head_ip: 192.168.1.10
  worker_ips: [192.168.1.11, 192.168.1.12]

auth:
  ssh_user: labyrinth
  # ssh_private_key: ~/.ssh/id_ed25519

# Every listed machine is used: no autoscaling on a fixed set of machines.
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

# The token travels with the launcher's file sync (over SSH); Ray reads it from the default path.
file_mounts:
  "~/.ray/auth_token": "~/.ray/auth_token"

setup_commands:
  - cd ~/labyrinth-dagger && bash deploy/setup.sh

# Explicit CPU counts (all cores of each machine, one expert worker per CPU) and token authentication
# on every node, as Ray recommends on a shared network. The Zenoh router runs on the head, for the
# online roles and for `labyrinth monitor`.
head_start_ray_commands:
  - ~/labyrinth-dagger/.venv/bin/ray stop
  - >-
    RAY_AUTH_MODE=token RAY_worker_niceness=0 ~/labyrinth-dagger/.venv/bin/ray start --head --port=6379 --num-cpus=$(nproc)
    --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml
  # The router admits only the roles (mutual TLS, the roles' access control): the certificates are made once
  # on the head, for its address, where deploy/cluster.sh looks for them.
  - >-
    mkdir -p ~/.local/state/labyrinth-cluster && hostname -I | awk '{print $1}' > ~/.local/state/labyrinth-cluster/head_ip &&
    (test -s ~/.local/state/labyrinth-cluster/certs/ca.pem || ~/labyrinth-dagger/.venv/bin/labyrinth certs
    --out ~/.local/state/labyrinth-cluster/certs --host $(hostname -I | awk '{print $1}') --host $(hostname)) &&
    (nohup ~/labyrinth-dagger/.venv/bin/labyrinth router --listen tls/0.0.0.0:7447 --certs ~/.local/state/labyrinth-cluster/certs
    > ~/.local/state/labyrinth-cluster/router.log 2>&1 & echo $! > ~/.local/state/labyrinth-cluster/router.pid)

worker_start_ray_commands:
  - ~/labyrinth-dagger/.venv/bin/ray stop
  - RAY_AUTH_MODE=token RAY_worker_niceness=0 ~/labyrinth-dagger/.venv/bin/ray start --address=$RAY_HEAD_IP:6379 --num-cpus=$(nproc)
