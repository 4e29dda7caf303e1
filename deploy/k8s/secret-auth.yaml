# The bearer token every rpgpe call carries (--auth-token-file /etc/rpgpe/token/token).
# REPLACE the placeholder before applying, e.g. with the token deploy/gen-secrets.sh wrote:
#   kubectl -n rpgpe create secret generic rpgpe-auth --from-file=token=deploy/secrets/token \
#     --dry-run=client -o yaml > deploy/k8s/secret-auth.yaml
# (`kubectl apply -k` applies this file again each time: keep the real value here, or drop the
# file from kustomization.yaml and create the Secret with kubectl yourself.)
apiVersion: v1
kind: Secret
metadata:
  name: rpgpe-auth
  namespace: rpgpe
  labels:
    app.kubernetes.io/part-of: rpgpe
type: Opaque
stringData:
  token: REPLACE-ME-with-a-long-random-token
