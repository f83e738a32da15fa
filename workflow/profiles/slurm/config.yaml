# Slurm through snakemake-executor-plugin-slurm: every job is an sbatch submission with the
# rule's threads (cpus-per-task), mem_mb and runtime (minutes). The outputs must be on a
# filesystem every node sees (the working folder).
executor: slurm
jobs: 8
latency-wait: 30
rerun-incomplete: true
printshellcmds: true
default-resources:
  slurm_partition: debug
  runtime: 30
  mem_mb: 1000
# Without slurmdbd (workflow/slurm-localhost.sh) `sacct` fails and the plugin would wait
# forever: ask squeue instead (the cluster's MinJobAge keeps finished jobs listed). A site
# with accounting can drop this line and use the default (sacct).
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 5
