# One cluster bake as a Kubernetes Indexed Job: 4 pods, pod K bakes shard K/4
# (JOB_COMPLETION_INDEX, set by Kubernetes for Indexed Jobs) into /data/out/shards on a shared
# ReadWriteMany volume that also holds the scene. When it completes, run merge-job.yaml.
# A failed index is retried on its own (backoffLimitPerIndex, Kubernetes >= 1.29); re-running
# one shard by hand: `obscurance bake ... --shard K/4` into the same directory.
# The image must contain the `obscurance` binary. Checked by tests/it/cluster.rs for its
# required fields only; it is not run in CI.
apiVersion: batch/v1
kind: Job
metadata:
  name: obscurance-bake
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  maxFailedIndexes: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: bake
          image: obscurance:latest
          command: ["obscurance"]
          args:
            - "bake"
            - "/data/scenes/table-and-chair.obj"
            - "-o"
            - "/data/out/shards"
            - "--shards"
            - "4"
            - "--quiet"
            - "--samples"
            - "1024"
          resources:
            requests:
              cpu: "2"
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: obscurance-data
