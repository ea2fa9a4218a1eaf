# Learn a field bank as a Kubernetes Indexed Job: one pod per shard (completions = shards). Kubernetes sets
# JOB_COMPLETION_INDEX but not the count, so the count is passed as --shard-count and must equal `completions`.
# A failed pod is re-created with the same index and resumes from the checkpoints on the shared volume.
# Merge afterwards: `vfield bank merge --out /work/banks/kitti.safetensors /work/banks/kitti.shard-*-of-6.safetensors`.
apiVersion: batch/v1
kind: Job
metadata:
  name: vfield-learn
spec:
  completionMode: Indexed
  completions: 6
  parallelism: 6
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: learn
          image: registry.example/vfield:latest   # an image with the `vfield` binary
          command:
            - vfield
            - learn
            - --run=/work/runs/pointpillars_kitti
            - --data=/work/datasets/kitti
            - --out=/work/banks/kitti.safetensors
            - --config=/work/configs/learn.toml
            - --shard-count=6
          resources:
            requests: { cpu: "8", memory: 16Gi }
          volumeMounts:
            - { name: work, mountPath: /work }
      volumes:
        - name: work
          persistentVolumeClaim: { claimName: vfield-work }
