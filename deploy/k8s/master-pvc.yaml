# Results of every experiment the master runs (one folder per experiment under /results).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: poms-results
  labels:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: master
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 10Gi
