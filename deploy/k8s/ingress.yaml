# ingress-nginx: WebSocket upgrade is automatic; long read timeouts keep idle viewer sessions
# open, and the affinity cookie keeps a session on its replica.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: mmvi
  labels:
    app.kubernetes.io/name: mmvi
  annotations:
    nginx.ingress.kubernetes.io/affinity: cookie
    nginx.ingress.kubernetes.io/affinity-mode: persistent
    nginx.ingress.kubernetes.io/session-cookie-name: mmvi-replica
    nginx.ingress.kubernetes.io/session-cookie-max-age: "10800"
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-body-size: 2g
    cert-manager.io/cluster-issuer: letsencrypt
spec:
  ingressClassName: nginx
  tls:
    - hosts: ["mmvi.example.org"]
      secretName: mmvi-tls
  rules:
    - host: mmvi.example.org
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: mmvi
                port:
                  name: http
