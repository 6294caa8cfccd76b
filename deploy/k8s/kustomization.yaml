# kubectl apply -k deploy/k8s      (create the poms-token Secret first: secret.example.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
# namespace: poms
labels:
  - pairs:
      app.kubernetes.io/part-of: poms
resources:
  - master-pvc.yaml
  - master-deployment.yaml
  - master-service.yaml
  - worker-deployment.yaml
  - hpa.yaml
# Point the manifests at your registry's copy of the image built from deploy/Dockerfile:
images:
  - name: poms
    newName: poms
    newTag: latest
