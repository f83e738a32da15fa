# One machine: `--cores` is what the jobs may use together; each rule's `threads` and
# `mem_mb` (workflow/Snakefile) let Snakemake run two 1-thread or one 2-thread job at once.
cores: 2
resources:
  mem_mb: 6000
rerun-incomplete: true
printshellcmds: true
