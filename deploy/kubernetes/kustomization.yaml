# brickray on Kubernetes: make the secrets (deploy/kubernetes/make-secrets.sh writes
# secrets.local.yaml; `kubectl apply -f` it), push the image (Dockerfile), then
# `kubectl apply -k deploy/kubernetes`.
# Scale the render nodes with the StatefulSet's replicas and NODES (both, together).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: brickray
resources:
  - namespace.yaml
  - store-volume.yaml
  - master.yaml
  - nodes.yaml
images:
  - name: brickray
    newName: registry.example.org/brickray
    newTag: "0.1.0"
