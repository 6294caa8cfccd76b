# Stateless evaluators that dial in to the master: scale freely (or with hpa.yaml).
# They serve no port, so they have no readiness probe; a worker that loses the master
# reconnects with backoff, and the master re-queues the batches of a silent worker.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: poms-worker
  labels:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: worker
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: poms
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: poms
        app.kubernetes.io/component: worker
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      terminationGracePeriodSeconds: 30
      containers:
        - name: worker
          image: poms:latest
          imagePullPolicy: IfNotPresent
          command: ["poms-worker", "--master", "http://poms-master:50051"]
          envFrom:
            # POMS_TOKEN, see secret.example.yaml
            - secretRef:
                name: poms-token
          env:
            - name: POMS_LOG_FORMAT
              value: json
            # Rollout threads: the CPU limit (the default, 0, also reads the cgroup quota).
            - name: POMS_THREADS
              value: "2"
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
