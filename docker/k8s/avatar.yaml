# The avatar server on Kubernetes (docs/deploy.md): a StatefulSet, so every replica has a
# stable name that its sessions' URLs carry (AVATAR_PUBLIC_URL), a Service for new sessions
# (ready replicas only) and a headless Service that keeps every replica addressable, even one
# that is not ready because all its session slots are taken.
# Namespace "avatar"; the router (router.yaml) resolves avatar-N.avatar-pods.avatar.svc.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: avatar
  namespace: avatar
  labels: {app: avatar}
spec:
  serviceName: avatar-pods
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app: avatar}
  template:
    metadata:
      labels: {app: avatar}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # preStop drain (<= AVATAR_DRAIN_TIMEOUT_S + 5) + uvicorn's graceful 20 s + margin
      terminationGracePeriodSeconds: 75
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: avatar
          image: style-avatar:cpu
          ports:
            - {name: http, containerPort: 8000}
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            - name: AVATAR_PUBLIC_URL
              value: https://avatars.example.com/pods/$(POD_NAME)
            - name: AVATAR_ALLOWED_ORIGINS
              value: '["https://avatars.example.com"]'
            - name: AVATAR_FORWARDED_ALLOW_IPS
              value: "*"
            - name: AVATAR_MAX_SESSIONS
              value: "auto"            # calibrated at start-up on the node's CPU
            - name: AVATAR_DRAIN_TIMEOUT_S
              value: "30"
            - name: AVATAR_GRACEFUL_SHUTDOWN_S
              value: "20"
            - name: AVATAR_API_KEYS
              valueFrom: {secretKeyRef: {name: avatar-api-keys, key: AVATAR_API_KEYS}}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3      # 30 s: longer than any stall a drain or GC could cause
          startupProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 2
            failureThreshold: 60
          lifecycle:
            preStop:
              exec:
                command: ["python", "-m", "avatar_runtime.cli", "drain"]
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
            # more avatars, read-only: each is a bundle directory under /app/avatars
            # - {name: bundles, mountPath: /app/avatars/my_avatar, readOnly: true}
      volumes:
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 256Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: avatar
  namespace: avatar
spec:
  selector: {app: avatar}
  ports:
    - {name: http, port: 8000, targetPort: http}
---
apiVersion: v1
kind: Service
metadata:
  name: avatar-pods
  namespace: avatar
spec:
  clusterIP: None
  publishNotReadyAddresses: true   # a full replica still serves its own sessions
  selector: {app: avatar}
  ports:
    - {name: http, port: 8000, targetPort: http}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: avatar
  namespace: avatar
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app: avatar}
---
# Scale on the share of its calibrated session limit each replica holds (prometheus-adapter
# exposing the session_utilization gauge as
# a pods metric), with CPU as the second signal.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: avatar
  namespace: avatar
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: StatefulSet, name: avatar}
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Pods
      pods:
        metric: {name: session_utilization}
        target: {type: AverageValue, averageValue: 800m}   # 80 % of each replica's calibrated limit
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 85}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
