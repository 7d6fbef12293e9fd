#!/usr/bin/env bash
# Validates deploy/kubernetes offline: renders the kustomization (its resources, namespace and
# image; the subset of kustomize it uses) and the secrets make-secrets.sh writes, and checks
# them with `kubernetes-validate --strict` (PyPI; it ships its schemas), after making sure that
# the check rejects a manifest with an unknown field. Installs kubernetes-validate with pip if
# missing; exits 77 (skipped) when it cannot.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
k8s=$root/deploy/kubernetes
if ! command -v kubernetes-validate > /dev/null; then
  python3 -m pip install -q kubernetes-validate > /tmp/validate_k8s_pip.log 2>&1 ||
    { echo "validate_k8s: SKIPPED: cannot install kubernetes-validate (see /tmp/validate_k8s_pip.log)"; exit 77; }
fi
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
python3 - "$k8s" "$out/rendered.yaml" << 'PY'
import sys, yaml, pathlib
k8s, out = pathlib.Path(sys.argv[1]), sys.argv[2]
kz = yaml.safe_load((k8s / "kustomization.yaml").read_text())
cluster_scoped = {"Namespace", "PersistentVolume", "StorageClass", "ClusterRole", "ClusterRoleBinding"}
images = {i["name"]: i for i in kz.get("images", [])}
docs = []
for r in kz["resources"]:
    for d in yaml.safe_load_all((k8s / r).read_text()):
        if d is None:
            continue
        if d["kind"] not in cluster_scoped and "namespace" in kz:
            d["metadata"]["namespace"] = kz["namespace"]
        spec = d.get("spec", {}).get("template", {}).get("spec", {})
        for c in spec.get("containers", []) + spec.get("initContainers", []):
            i = images.get(c["image"])
            if i:
                c["image"] = f'{i.get("newName", i["name"])}:{i["newTag"]}'
        docs.append(d)
pathlib.Path(out).write_text(yaml.safe_dump_all(docs, sort_keys=False))
print(f"validate_k8s: rendered {len(docs)} resources: " + ", ".join(f'{d["kind"]}/{d["metadata"]["name"]}' for d in docs))
PY
# The check must be able to fail: an unknown field in a container is rejected.
sed 's/^\(\s*\)readinessProbe:/\1readinesProbe:/' "$out/rendered.yaml" > "$out/typo.yaml"
if kubernetes-validate --strict --quiet "$out/typo.yaml" > "$out/typo.log" 2>&1; then
  echo "validate_k8s: FAILED: kubernetes-validate --strict accepted an unknown field" >&2
  exit 1
fi
kubernetes-validate --strict "$out/rendered.yaml"
# The secrets as make-secrets.sh writes them (a copy of the folder: nothing is left in the tree).
# (with deploy/secrets.sh beside it, as in the tree: make-secrets.sh sources ../secrets.sh).
cp -r "$k8s" "$out/k8s"
cp "$root/deploy/secrets.sh" "$out/secrets.sh"
bash "$out/k8s/make-secrets.sh" 2 brickray > /dev/null
kubernetes-validate --strict "$out/k8s/secrets.local.yaml" "$k8s/secrets.example.yaml"
echo "validate_k8s: PASSED (kubernetes-validate --strict, Kubernetes $(kubernetes-validate --version 2>&1 | tail -1))"
