# The data directory (.mmvi files, manifests), shared by all replicas: ReadWriteMany storage
# (NFS, CephFS, EFS, Filestore...). Uploads are written to a temporary file and renamed, so
# a replica that dies mid-upload leaves no half file here.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mmvi-data
  labels:
    app.kubernetes.io/name: mmvi
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 200Gi
