# JSON patch (RFC 6902) applied to the coordinator StatefulSet and the worker Deployment:
# appends --mtls to the arguments of their (only) container. The TLS files are mounted already.
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --mtls
