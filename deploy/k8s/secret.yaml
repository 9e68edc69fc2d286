# Tokens and roles (see docs/operations.md). Replace the example before applying, or create it
# with: kubectl -n mmvi create secret generic mmvi-tokens --from-file=tokens.toml
apiVersion: v1
kind: Secret
metadata:
  name: mmvi-tokens
  labels:
    app.kubernetes.io/name: mmvi
type: Opaque
stringData:
  tokens.toml: |
    [[tokens]]
    name = "admin"
    token = "change-me-to-a-long-random-string"
    role = "admin"
