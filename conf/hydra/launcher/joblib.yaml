# Joblib launcher: the runs of a sweep in parallel local worker processes (loky backend).
#
#   lsindy-train -m hydra/launcher=joblib system=single_pendulum,double_pendulum seed=0,1,2
#   lsindy-train -m hydra/launcher=joblib hydra.launcher.n_jobs=8 ...   # more workers
#
# Needs the hydra-joblib-launcher plugin (a dependency of lsindy_torch). The plugin registers
# a `joblib` config of its own (n_jobs: -1, one worker per core); this file replaces it with a
# conservative n_jobs: 2, so two runs share the machine. Each worker's torch uses
# cores / n_jobs threads (loky caps them), so raise n_jobs rather than oversubscribe.
#
# The file is complete on its own (`_target_` and every field), so it keeps working when
# Hydra stops matching a file to the ConfigStore schema of the same name; until then Hydra
# validates it against the plugin's schema and prints a one-line deprecation note
# ("validated against ConfigStore schema with the same name"), which is harmless.
# (A `defaults: [joblib]` list cannot be used here: it would name this very file.)
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2
backend: loky
prefer: processes
require: null
verbose: 0
timeout: null        # per task; milliseconds for loky
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
