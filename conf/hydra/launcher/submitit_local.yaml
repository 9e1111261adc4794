# Submitit launcher, local mode: every run of the sweep is a submitit job started as a local
# subprocess, exactly as it would be on Slurm (pickled task, job folder, logs, timeout). It
# is the way to try the Slurm path on one machine before submitting (submitit_slurm.yaml).
#
#   lsindy-train -m hydra/launcher=submitit_local system=single_pendulum,double_pendulum
#
# All jobs start at once (local mode has no queue): for many runs on one machine use
# hydra/launcher=joblib instead. Job logs: <sweep dir>/.submitit/<job id>/.
# Needs the hydra-submitit-launcher plugin (a dependency of lsindy_torch). The file is
# complete on its own; Hydra's one-line deprecation note about the ConfigStore schema of the
# same name is harmless (see joblib.yaml).
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 60      # a job still running after this is killed (then listed as incomplete)
cpus_per_task: 1     # informational in local mode
gpus_per_node: null
tasks_per_node: 1
mem_gb: 4            # informational in local mode
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
