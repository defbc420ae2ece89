# Dask for `rca eval --cluster` / `rca dataset build --cluster` (training/cluster.py reads it
# for a local cluster; start a lab's workers with DASK_CONFIG=config/dask dask worker ...).
distributed:
  nanny:
    # Dask's default sets MALLOC_TRIM_THRESHOLD_, which turns off glibc's adaptive mmap
    # threshold: every camera frame's buffers are then mapped and unmapped again (16 s of
    # system time against 1 s in the process pool, each run 1.6x slower here); it also
    # pins the numeric libraries to one thread, which the process pool does not.
    pre-spawn-environ: {}
