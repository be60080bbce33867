# SLURM launcher for `torchpose <command> --multirun`: one SLURM job (array task) per sweep job, e.g. one
# per video. A preset over `submitit_slurm` of the hydra-submitit-launcher plugin, which is not installed
# by default:
#
#   pip install hydra-submitit-launcher          # into torchpose's environment, on the login node
#   torchpose track --multirun hydra/launcher=submitit_slurm_torchpose \
#       video=/data/a.mp4,/data/b.mp4 output_dir=/scratch/tracks hydra.launcher.partition=gpu
#
# With one output_dir for every job, each job writes output_dir/<video stem>-<config hash>/ and a re-run
# skips the videos already done (torchpose/batch.py); a single job can also take a whole folder
# (video=/data/videos). Any field below can be overridden as hydra.launcher.<field>=..., and every other
# field of the plugin's SlurmQueueConf (qos, account, constraint, setup, additional_parameters, ...) as
# well. Without the plugin, Hydra stops with "Could not find 'hydra/launcher/submitit_slurm'".
defaults:
  - submitit_slurm

# Minutes before SLURM kills a job (a 10-minute 25 fps 720p video is well inside on one GPU).
timeout_min: 120
# One task per job: torchpose tracks one video per process (torch uses the job's cores).
tasks_per_node: 1
nodes: 1
cpus_per_task: 4
# One GPU per job (device=auto picks it); set hydra.launcher.gpus_per_node=0 for CPU-only partitions.
gpus_per_node: 1
mem_gb: 16
# SLURM partition: set it for your cluster (null = the cluster's default partition).
partition: null
# At most this many jobs of the array run at once.
array_parallelism: 64
# submitit's job files and logs (stdout/stderr of each job) under the sweep folder.
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
name: torchpose-${hydra.job.name}
