# Render an iternet-rgbd dataset as a Kubernetes Indexed Job: each pod renders the scenes
# k with k % completions == JOB_COMPLETION_INDEX (set by Kubernetes for Indexed Jobs;
# --shard-count must equal .spec.completions). Finished views are skipped on retry.
#
#   kubectl apply -f deploy/k8s-synth-job.yaml
#
# Build an image that contains the `iternet` binary (cargo build --release) and mount a
# shared volume at /data (ReadWriteMany, e.g. NFS or a CSI filesystem).
apiVersion: batch/v1
kind: Job
metadata:
  name: iternet-synth
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: synth
          image: registry.example.org/iternet:latest
          command: ["iternet", "synth", "--out", "/data/iternet-rooms", "--scenes", "3214",
                    "--views", "4", "--width", "640", "--height", "480", "--spp", "512",
                    "--seed", "0", "--shard-count", "16"]
          resources:
            requests: { cpu: "8", memory: 4Gi }
            limits: { cpu: "8", memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: iternet-data
