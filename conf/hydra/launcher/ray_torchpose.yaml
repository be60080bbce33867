# Ray launcher for `torchpose <command> --multirun`: every sweep job (e.g. one per video) runs as a Ray task,
# on a local Ray instance (the default: started and stopped by the launcher) or an existing cluster. A preset
# over `ray` of the hydra-ray-launcher plugin, which is not installed by default:
#
#   pip install hydra-ray-launcher               # brings ray[default]; tested with ray 2.61.0, plugin 1.2.2
#   # the plugin asks for cloudpickle<3, which joblib 1.6 (the joblib launcher) does not accept: give Ray
#   # its own environment if you use both launchers
#   torchpose track --multirun hydra/launcher=ray_torchpose video=a.mp4,b.mp4 output_dir=tracks
#   # on a running cluster (`ray start --head` on the head node, `ray start --address=HEAD:6379` on workers):
#   torchpose track --multirun hydra/launcher=ray_torchpose hydra.launcher.ray.init.address=auto ...
#
# With one output_dir for every job, each job writes output_dir/<video stem>-<config hash>/ and a re-run
# skips the videos already done (torchpose/batch.py). Any value below can be overridden, e.g.
# hydra.launcher.ray.remote.num_gpus=1 to give each job a GPU. Without the plugin, Hydra stops with
# "Could not find 'hydra/launcher/ray'".
defaults:
  - ray

ray:
  # Arguments of ray.init(): address null = start a local Ray instance for this sweep; "auto" = join the
  # cluster of this machine; "ray://HEAD:10001" = a remote cluster through Ray Client.
  init:
    address: null
    # Local instance only: cores Ray may use (null = all of this machine's).
    num_cpus: null
    include_dashboard: false
  # Resources of each job's Ray task (ray.remote()): one core; num_gpus: 1 on GPU nodes.
  remote:
    num_cpus: 1
    num_gpus: 0
    max_calls: 1
