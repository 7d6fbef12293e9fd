# The render nodes: one Pod per Kubernetes node (required anti-affinity), each holding the
# node's DataServer and its workers, which share the Pod's /dev/shm (a memory-backed emptyDir,
# sized to the cache) and the DataServer's Unix socket (/run/brickray). A StatefulSet, not a
# DaemonSet: brickray's chunk ownership needs each DataServer's index among NODES and the
# ordered list of its peers, which a StatefulSet's ordinals and stable DNS names give
# (brickray-node-I.brickray-nodes...); a DaemonSet's Pods have neither. replicas, NODES and
# PEERS go together.
apiVersion: v1
kind: Service
metadata:
  name: brickray-nodes
  labels: {app.kubernetes.io/name: brickray}
spec:
  clusterIP: None  # headless: each Pod's own DNS name, for the peers
  publishNotReadyAddresses: true
  selector: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: node}
  ports:
    - {name: dataserver, port: 7010, targetPort: dataserver}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: brickray-node
  labels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: node}
spec:
  serviceName: brickray-nodes
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: node}
  template:
    metadata:
      labels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: node}
    spec:
      affinity:
        podAntiAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            - labelSelector:
                matchLabels: {app.kubernetes.io/name: brickray, app.kubernetes.io/component: node}
              topologyKey: kubernetes.io/hostname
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
        - name: dataserver
          image: brickray
          command: ["/bin/sh", "-c"]
          # The node index is the Pod's ordinal (brickray-node-I).
          args:
            - >-
              exec brickray-dataserver --store /store/data.zarr --socket /run/brickray/dataserver.sock
              --cache-bytes "$CACHE_BYTES" --node "${HOSTNAME##*-}" --nodes "$NODES" --listen 0.0.0.0:7010
              --health-listen 0.0.0.0:7012 --peers "$PEERS" --shm-name /brickray-node
              --secret-file /private/secret --tls-cert /private/cert.pem --tls-key /private/key.pem --tls-ca /private/ca.pem
          env:
            - {name: CACHE_BYTES, value: "4G"}
            - {name: NODES, value: "2"}
            - name: PEERS
              value: brickray-node-0.brickray-nodes.brickray.svc.cluster.local:7010,brickray-node-1.brickray-nodes.brickray.svc.cluster.local:7010
          ports:
            - {name: dataserver, containerPort: 7010}
            - {name: health, containerPort: 7012}
          readinessProbe:
            grpc: {port: 7012}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 7012}
            periodSeconds: 10
            failureThreshold: 3
          # The cache's pages (in /dev/shm, charged to this container) plus the process's own
          # (the stored-chunk cache is a quarter of the cache by default).
          resources:
            requests: {cpu: "500m", memory: 5Gi}
            limits: {memory: 6Gi}
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
            - {name: run, mountPath: /run/brickray}
            - {name: store, mountPath: /store, readOnly: true}
            - {name: private, mountPath: /private, readOnly: true}
        - name: worker
          image: brickray
          command: ["brickray-worker"]
          args:
            - --master=brickray-master.brickray.svc.cluster.local:7001
            - --dataserver=/run/brickray/dataserver.sock
            - --secret-file=/private/secret
            - --tls-ca=/private/ca.pem
          resources:
            requests: {cpu: "4", memory: 1Gi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
            - {name: run, mountPath: /run/brickray}
            - {name: private, mountPath: /private, readOnly: true}
      volumes:
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 4Gi}  # = CACHE_BYTES
        - name: run
          emptyDir: {}
        - name: store
          persistentVolumeClaim: {claimName: brickray-store, readOnly: true}
        - name: auth
          secret: {secretName: brickray-auth, defaultMode: 0440}
        - name: tls
          secret: {secretName: brickray-tls, defaultMode: 0440}
        - name: private
          emptyDir: {medium: Memory, sizeLimit: 1Mi}
