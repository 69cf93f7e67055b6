# Merges the shards of bake-indexed-job.yaml into /data/out (the files one bake writes). Apply
# it after that Job completed, e.g.
#   kubectl wait --for=condition=complete job/obscurance-bake --timeout=24h && kubectl apply -f merge-job.yaml
# The merge checks that every shard is there, once, with the same scene and parameters.
# Checked by tests/it/cluster.rs for its required fields only; it is not run in CI.
apiVersion: batch/v1
kind: Job
metadata:
  name: obscurance-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: obscurance:latest
          command: ["obscurance"]
          args:
            - "merge"
            - "/data/out/shards"
            - "-o"
            - "/data/out"
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: obscurance-data
