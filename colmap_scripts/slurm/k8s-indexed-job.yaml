# Sharded `tiepoint match` as a Kubernetes Indexed Job: pod K of N (the Job's
# completion index, JOB_COMPLETION_INDEX) matches shard K of N into
# /data/shards/shard-K-of-N/ with `--shard auto --shard_count N`; no pod writes the
# database. Once the Job is complete, one `tiepoint merge_shards` writes it (the second
# document below, applied after the first has completed).
#
# Before applying, set:
#   image:          an image with the tiepoint binary on PATH and its XFeat weights
#                   (TIEPOINT_CACHE below; colmap_scripts/setup.sh puts them in
#                   ~/.cache/tiepoint)
#   completions and --shard_count: N, the same number; parallelism: how many pods at once
#   claimName:      a ReadWriteMany volume holding /data/images (the image folder); the
#                   shard stores and the database are written there
#   resources:      per pod, as for the Slurm array's --cpus-per-task and --mem;
#                   RAYON_NUM_THREADS = the CPUs requested
#   the match options after --shard_store: the same in both documents
#
# Run:
#   kubectl apply -f k8s-indexed-job.yaml --selector=step=match
#   kubectl wait --for=condition=complete --timeout=24h job/tiepoint-match
#   kubectl apply -f k8s-indexed-job.yaml --selector=step=merge
#   kubectl wait --for=condition=complete --timeout=1h job/tiepoint-merge
# A failed pod is retried (backoffLimitPerIndex needs Kubernetes 1.28 and later; older
# clusters count backoffLimit over all pods); a retry skips the pairs its shard store
# already holds. --require_complete makes the merge write nothing (exit 2, the missing
# pairs named in its log) when a shard is incomplete.
apiVersion: batch/v1
kind: Job
metadata:
  name: tiepoint-match
  labels:
    app: tiepoint
    step: match
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app: tiepoint
        step: match
    spec:
      restartPolicy: Never
      containers:
        - name: match
          image: tiepoint:latest
          command:
            - tiepoint
            - match
            - --database_path
            - /data/database.db
            - --image_path
            - /data/images
            - --shard
            - auto
            - --shard_count
            - "4"
            - --shard_store
            - /data/shards
          env:
            - name: TIEPOINT_CACHE
              value: /root/.cache/tiepoint
            - name: RAYON_NUM_THREADS
              value: "4"
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: tiepoint-data
---
apiVersion: batch/v1
kind: Job
metadata:
  name: tiepoint-merge
  labels:
    app: tiepoint
    step: merge
spec:
  completions: 1
  backoffLimit: 0
  template:
    metadata:
      labels:
        app: tiepoint
        step: merge
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: tiepoint:latest
          command:
            - tiepoint
            - merge_shards
            - --database_path
            - /data/database.db
            - --image_path
            - /data/images
            - --shard_store
            - /data/shards
            - --require_complete
          env:
            - name: TIEPOINT_CACHE
              value: /root/.cache/tiepoint
          resources:
            requests:
              cpu: "1"
              memory: 4Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: tiepoint-data
