# The two Secrets the manifests mount, with placeholders: deploy/kubernetes/make-secrets.sh
# writes secrets.local.yaml with a fresh client token, cluster secret and TLS CA + certificate
# for the services' DNS names. Never apply these values.
apiVersion: v1
kind: Secret
metadata:
  name: brickray-auth
  namespace: brickray
type: Opaque
stringData:
  token: REPLACE-WITH-make-secrets.sh
  secret: REPLACE-WITH-make-secrets.sh
---
apiVersion: v1
kind: Secret
metadata:
  name: brickray-tls
  namespace: brickray
type: Opaque
stringData:
  ca.pem: REPLACE-WITH-make-secrets.sh
  cert.pem: REPLACE-WITH-make-secrets.sh
  key.pem: REPLACE-WITH-make-secrets.sh
