# The benchmark (`vfield bench kitti`) as a Kubernetes Indexed Job: one pod per shard of the jobs (completions =
# shards), all on one shared volume. Kubernetes sets JOB_COMPLETION_INDEX but not the count, so the count is passed
# as --shard-count and must equal `completions`. A re-created pod reuses every job that is done. Afterwards, from any
# pod that mounts the volume: `vfield bench report /work/bench-kitti`.
apiVersion: batch/v1
kind: Job
metadata:
  name: vfield-bench
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: bench
          image: registry.example/vfield:latest   # an image with the `vfield` binary
          command:
            - vfield
            - bench
            - kitti
            - --profile=default
            - --seeds=3
            - --out=/work/bench-kitti
            - --shard-count=8
            - --quiet
          resources:
            requests: { cpu: "8", memory: 32Gi }
          volumeMounts:
            - { name: work, mountPath: /work }
      volumes:
        - name: work
          persistentVolumeClaim: { claimName: vfield-work }
