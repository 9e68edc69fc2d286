apiVersion: v1
kind: Service
metadata:
  name: mmvi
  labels:
    app.kubernetes.io/name: mmvi
spec:
  selector:
    app.kubernetes.io/name: mmvi
  ports:
    - name: http
      port: 80
      targetPort: http
  # A WebSocket session stays on its replica (the ingress pins by cookie as well).
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP:
      timeoutSeconds: 10800
