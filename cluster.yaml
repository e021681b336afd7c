# Drover on AWS with Ray's cluster launcher: `ray up cluster.yaml`, then submit jobs through an SSH
# tunnel (`ray dashboard cluster.yaml` forwards 127.0.0.1:8265) and `ray down cluster.yaml` at the end.
#
# Placement (app/placement.py, `drover train --placement resources`): env runners ask for one unit of
# `drover_env_runner`, which only the CPU workers advertise (one per vCPU); remote learners ask for one
# unit of `drover_learner` (plus a GPU with `--set learners.num_gpus_per_learner=1`), which only the
# GPU workers advertise. The head advertises neither: it runs the GCS, the dashboard and the job driver.
# The dashboard binds to 127.0.0.1 on the head; nothing but SSH is opened to the outside.
cluster_name: drover

max_workers: 34
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    resources: {"CPU": 4}
    node_config:
      InstanceType: m6i.xlarge
      ImageId: ami-0a2363a9cff180a64  # Ubuntu 22.04 Deep Learning Base (us-west-2); replace per region
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
  cpu_worker:  # env runners: MuJoCo / highway-env stepping
    min_workers: 0
    max_workers: 32
    resources: {"CPU": 16, "drover_env_runner": 16}
    node_config:
      InstanceType: c6i.4xlarge
      ImageId: ami-0a2363a9cff180a64
      InstanceMarketOptions:
        MarketType: spot
  gpu_worker:  # learners: DDP over NCCL, one GPU each
    min_workers: 0
    max_workers: 2
    resources: {"CPU": 8, "GPU": 1, "drover_learner": 1}
    node_config:
      InstanceType: g5.2xlarge
      ImageId: ami-0a2363a9cff180a64

head_node_type: head

file_mounts:
  /home/ubuntu/drover: .

rsync_exclude:
  - "**/.git"
  - "**/.venv"
  - "**/runs"

setup_commands:
  - sudo apt-get update -qq && sudo apt-get install -y -qq libegl1 libegl-mesa0 libosmesa6
  - python3 -m venv ~/drover-venv
  - ~/drover-venv/bin/pip install -q torch==2.13.0
  - ~/drover-venv/bin/pip install -q -e ~/drover
  - grep -q drover-venv ~/.bashrc || echo 'export PATH="$HOME/drover-venv/bin:$PATH"' >> ~/.bashrc

head_setup_commands:
  - ~/drover-venv/bin/pip install -q 'boto3>=1.26'

head_start_ray_commands:
  - ~/drover-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_task_events_max_num_task_in_gcs=10000 ~/drover-venv/bin/ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=127.0.0.1 --dashboard-port=8265
    --metrics-export-port=8080 --num-cpus=4

worker_start_ray_commands:
  - ~/drover-venv/bin/ray stop
  - >-
    ulimit -n 65536; ~/drover-venv/bin/ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --metrics-export-port=8080
