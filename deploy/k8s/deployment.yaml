apiVersion: apps/v1
kind: Deployment
metadata:
  name: mmvi
  labels:
    app.kubernetes.io/name: mmvi
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mmvi
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mmvi
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # GPU nodes only (label set by the NVIDIA GPU operator / node feature discovery).
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 60
      containers:
        - name: mmvi
          image: registry.example.org/mmvi:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["--listen", "0.0.0.0:8080", "--data-dir", "/var/lib/mmvi/data", "--tokens", "/etc/mmvi/tokens.toml"]
          env:
            - name: RUST_LOG
              value: info
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: graphics,compute,utility
            # The Ingress's host name (deploy/k8s/ingress.yaml): the Host/Origin checks
            # accept it besides the pod's addresses.
            - name: MMVI_ALLOWED_HOSTS
              value: mmvi.example.org
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          readinessProbe:
            httpGet:
              path: /api/health
              port: http
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /api/health
              port: http
            initialDelaySeconds: 20
            periodSeconds: 15
            failureThreshold: 4
          resources:
            requests:
              cpu: "2"
              memory: 8Gi
              nvidia.com/gpu: 1
            limits:
              cpu: "8"
              memory: 32Gi
              nvidia.com/gpu: 1
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/mmvi/data
            - name: tokens
              mountPath: /etc/mmvi
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mmvi-data
        - name: tokens
          secret:
            secretName: mmvi-tokens
        - name: tmp
          emptyDir: {}
