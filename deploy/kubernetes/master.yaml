# The master: clients on port 7000 (the token), workers on port 7001 (the cluster secret), both
# TLS; a plaintext gRPC health port 7002 (only grpc.health.v1) for the probes, which cannot
# speak TLS.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: brickray-master
  labels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: master}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: master}
  template:
    metadata:
      labels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: master}
    spec:
      # Secrets arrive group-readable (fsGroup); brickray reads a secret only from a file no one
      # else may read (mode 0600), so they are copied into memory with that mode first.
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001, runAsNonRoot: true}
      initContainers:
        - name: private-secrets
          image: brickray
          command: ["/bin/sh", "-c", "cp /secrets/auth/* /secrets/tls/* /private/ && chmod 600 /private/*"]
          volumeMounts:
            - {name: auth, mountPath: /secrets/auth, readOnly: true}
            - {name: tls, mountPath: /secrets/tls, readOnly: true}
            - {name: private, mountPath: /private}
      containers:
        - name: master
          image: brickray
          command: ["brickray-master"]
          args:
            - --data=/store/data.zarr
            - --listen=0.0.0.0:7000
            - --worker-listen=0.0.0.0:7001
            - --health-listen=0.0.0.0:7002
            - --dataservers=$(DATASERVERS)
            - --token-file=/private/token
            - --secret-file=/private/secret
            - --tls-cert=/private/cert.pem
            - --tls-key=/private/key.pem
            - --tls-ca=/private/ca.pem
            - --frame-memory-mb=2000
          env:
            - name: DATASERVERS  # every node's DataServer, in node order (as NODES in nodes.yaml)
              value: brickray-node-0.brickray-nodes.brickray.svc.cluster.local:7010,brickray-node-1.brickray-nodes.brickray.svc.cluster.local:7010
          ports:
            - {name: clients, containerPort: 7000}
            - {name: workers, containerPort: 7001}
            - {name: health, containerPort: 7002}
          readinessProbe:
            grpc: {port: 7002}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 7002}
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests: {cpu: "1", memory: 3Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: store, mountPath: /store, readOnly: true}
            - {name: private, mountPath: /private, readOnly: true}
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: brickray-store, readOnly: true}
        - name: auth
          secret: {secretName: brickray-auth, defaultMode: 0440}
        - name: tls
          secret: {secretName: brickray-tls, defaultMode: 0440}
        - name: private
          emptyDir: {medium: Memory, sizeLimit: 1Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: brickray-master
  labels: {app.kubernetes.io/name: brickray}
spec:
  selector: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: master}
  ports:
    - {name: clients, port: 7000, targetPort: clients}
    - {name: workers, port: 7001, targetPort: workers}
