# Documented, not tested here (no cluster): snakemake-executor-plugin-kubernetes runs each
# job as a pod of the image below, with the rule's threads and mem_mb as its requests.
# Pods share no filesystem with this machine, so inputs and outputs go through a storage
# plugin (here S3; snakemake-storage-plugin-s3); the rules must first declare the stage
# folders as directory() outputs (a known gap): workflow/profiles/kubernetes/README.md.
executor: kubernetes
jobs: 50
default-storage-provider: s3
default-storage-prefix: s3://YOUR-BUCKET/deocclude
container-image: ghcr.io/YOUR-ORG/deocclude:0.1.0
kubernetes-namespace: default
rerun-incomplete: true
default-resources:
  mem_mb: 1000
  runtime: 30
