# Workers and clients reach the master at http://poms-master:50051.
apiVersion: v1
kind: Service
metadata:
  name: poms-master
  labels:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: master
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: poms
    app.kubernetes.io/component: master
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
