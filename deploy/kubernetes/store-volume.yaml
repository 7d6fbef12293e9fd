# The store (a brickray Zarr v3 store, e.g. from `brickray ingest`) on a volume every node
# mounts read-only: NFS, CephFS, a cloud file store. Bind this claim to yours.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: brickray-store
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests:
      storage: 100Gi
