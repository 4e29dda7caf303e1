apiVersion: v1
kind: Namespace
metadata:
  name: rpgpe
  labels:
    app.kubernetes.io/part-of: rpgpe
    # The pods run as non-root with a read-only root file system and no capabilities.
    pod-security.kubernetes.io/enforce: restricted
