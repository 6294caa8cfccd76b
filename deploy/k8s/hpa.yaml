# Example autoscaler for the workers (needs metrics-server). A busy worker keeps its CPUs
# saturated, an idle one (no experiment running) sits near zero, so CPU utilisation is a
# fair signal. While this is in use, `kubectl apply -k` resets replicas to the Deployment's
# value until the autoscaler acts again; delete `replicas` there if that matters.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: poms-worker
  labels:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: poms-worker
  minReplicas: 1
  maxReplicas: 16
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
