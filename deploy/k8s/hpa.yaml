# Scale on viewer sessions per replica (`mmvi_sessions` from /metrics, exposed to the HPA by
# prometheus-adapter as a Pods metric). One GPU per replica; the cluster autoscaler adds GPU nodes.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: mmvi
  labels:
    app.kubernetes.io/name: mmvi
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: mmvi
  minReplicas: 1
  maxReplicas: 8
  metrics:
    - type: Pods
      pods:
        metric:
          name: mmvi_sessions
        target:
          type: AverageValue
          averageValue: "6"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 600
