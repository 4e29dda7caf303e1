# TLS for every rpgpe connection, mounted at /etc/rpgpe/tls in the coordinator and the workers:
# one certificate (tls.crt, tls.key) for both, valid for the name rpgpe-coordinator (the
# workers dial it with --tls-server-name rpgpe-coordinator), for server and client
# authentication (mTLS, k8s/mtls/), and the CA that signed it (ca.crt).
# REPLACE the placeholders before applying; deploy/gen-secrets.sh makes all three files:
#   kubectl -n rpgpe create secret generic rpgpe-tls --from-file=deploy/secrets/tls.crt \
#     --from-file=deploy/secrets/tls.key --from-file=deploy/secrets/ca.crt \
#     --dry-run=client -o yaml > deploy/k8s/secret-tls.yaml
# (A cert-manager Certificate whose secretName is rpgpe-tls gives the same three keys.)
# Until then the daemons exit with "--tls-cert: ... is not PEM".
apiVersion: v1
kind: Secret
metadata:
  name: rpgpe-tls
  namespace: rpgpe
  labels:
    app.kubernetes.io/part-of: rpgpe
type: Opaque
stringData:
  tls.crt: REPLACE-ME-with-a-PEM-certificate
  tls.key: REPLACE-ME-with-its-PEM-private-key
  ca.crt: REPLACE-ME-with-the-PEM-CA-certificate
