# kubectl apply -k deploy/k8s        (kubectl kustomize deploy/k8s shows what is applied)
# Replace the placeholders in secret-auth.yaml and secret-tls.yaml first (deploy/README.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: rpgpe
resources:
  - namespace.yaml
  - secret-auth.yaml
  - secret-tls.yaml
  - coordinator.yaml
  - worker.yaml
# Mutual TLS (client certificates required on every listener): uncomment.
# components:
#   - mtls
images:
  # Where the cluster pulls the image from (docker build -f deploy/Dockerfile -t rpgpe .,
  # then push it): e.g. newName: registry.example.com/rpgpe, newTag: "0.1.0".
  - name: rpgpe
    newName: rpgpe
    newTag: latest
