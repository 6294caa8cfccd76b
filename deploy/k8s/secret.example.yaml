# The shared bearer token of the master, its workers and clients.
#
# NOT listed in kustomization.yaml, so a placeholder is never deployed. Create the real
# Secret once, either from the docker-compose env file:
#   kubectl create secret generic poms-token --from-env-file=deploy/poms.env
# or from a copy of this file with the placeholder replaced:
#   cp deploy/k8s/secret.example.yaml deploy/k8s/secret.yaml   # edit, keep out of git
#   kubectl apply -f deploy/k8s/secret.yaml
# Its keys become environment variables of the pods (envFrom), so the key is POMS_TOKEN.
apiVersion: v1
kind: Secret
metadata:
  name: poms-token
  labels:
    app.kubernetes.io/name: poms
type: Opaque
stringData:
  POMS_TOKEN: change-me-to-a-long-random-string
