# The master: one replica (it owns the experiments and their results folders), replaced
# with the Recreate strategy so two masters never write the same volume.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: poms-master
  labels:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: master
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: poms
      app.kubernetes.io/component: master
  template:
    metadata:
      labels:
        app.kubernetes.io/name: poms
        app.kubernetes.io/component: master
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: master
          image: poms:latest
          imagePullPolicy: IfNotPresent
          command: ["poms-master", "serve", "--listen", "0.0.0.0:50051", "--results", "/results"]
          envFrom:
            # POMS_TOKEN, see secret.example.yaml
            - secretRef:
                name: poms-token
          env:
            - name: POMS_LOG_FORMAT
              value: json
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # Native gRPC probes (Kubernetes >= 1.24) on grpc.health.v1.Health, which the
          # master serves without the token. With TLS on, use an exec probe instead:
          #   exec: {command: ["poms-master", "health", "--master", "https://127.0.0.1:50051", "--tls-ca", "/tls/ca.pem"]}
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /results
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
        - name: results
          persistentVolumeClaim:
            claimName: poms-results
