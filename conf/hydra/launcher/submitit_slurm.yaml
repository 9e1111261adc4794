# Submitit launcher on a Slurm cluster: every run of the sweep is one task of a Slurm job
# array (sbatch), for sweeps that outgrow one machine.
#
#   lsindy-train -m hydra/launcher=submitit_slurm hydra.launcher.partition=<partition> \
#       system=single_pendulum,cart_pendulum,double_pendulum,spherical_pendulum \
#       noise.sigma=0,1e-4,1e-3,2e-2,6e-2,1e-1 seed=0,1,2
#
# lsindy-train blocks until every job has finished, then `lsindy-summary <sweep dir>`.
# Try the same sweep with hydra/launcher=submitit_local first. Job logs and sbatch scripts:
# <sweep dir>/.submitit/<job id>/. Needs the hydra-submitit-launcher plugin (a dependency of
# lsindy_torch); the file is complete on its own (see joblib.yaml for Hydra's harmless
# deprecation note about the ConfigStore schema of the same name).
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# One run of the paper's protocol takes seconds to a few minutes on a CPU core; an hour
# leaves room for the larger libraries (cart pendulum) and busy nodes.
timeout_min: 60
cpus_per_task: 4
gpus_per_node: null  # the fit runs on CPU (device: cpu)
tasks_per_node: 1
mem_gb: 8
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
# Site-specific: null lets Slurm pick its default partition; set it for your cluster,
# e.g. hydra.launcher.partition=cpu (likewise account and qos).
partition: null
qos: null
account: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null    # leave null: Slurm rejects it together with mem_gb (--mem)
signal_delay_s: 120
max_num_timeout: 0   # no requeue on timeout: a run restarts from scratch, so it would only repeat
additional_parameters: {}
array_parallelism: 256
# torch sizes its thread pool by the node's cores, not by the allocation; pin it to it.
setup:
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task}
