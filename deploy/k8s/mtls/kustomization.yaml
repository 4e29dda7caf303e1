# Mutual TLS, as a kustomize Component: --mtls on the coordinator and the workers, so that every
# gRPC listener also requires a client certificate signed by ca.crt of the rpgpe-tls Secret. The
# coordinator and the workers present tls.crt (it must allow clientAuth, as the one from
# deploy/gen-secrets.sh does); the CLI then needs --tls-cert and --tls-key too.
# Enable it by uncommenting `components: [mtls]` in deploy/k8s/kustomization.yaml.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: mtls-patch.yaml
    target:
      group: apps
      version: v1
      kind: StatefulSet|Deployment
      labelSelector: app.kubernetes.io/part-of=rpgpe
