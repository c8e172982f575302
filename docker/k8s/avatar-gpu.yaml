# The GPU variant: the CUDA image (paper profile) with one GPU per replica. Apply instead of
# the StatefulSet of avatar.yaml (same name, same Services, router, HPA and PDB).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: avatar
  namespace: avatar
  labels: {app: avatar}
spec:
  serviceName: avatar-pods
  replicas: 1
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app: avatar}
  template:
    metadata:
      labels: {app: avatar}
    spec:
      terminationGracePeriodSeconds: 75
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: avatar
          image: style-avatar:cuda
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
              value: "4"               # set from bench_server.py on the card (T3)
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
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 2
            failureThreshold: 90
          lifecycle:
            preStop:
              exec:
                command: ["python", "-m", "avatar_runtime.cli", "drain"]
          resources:
            requests: {cpu: "4", memory: 4Gi, nvidia.com/gpu: 1}
            limits: {cpu: "8", memory: 8Gi, nvidia.com/gpu: 1}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 512Mi}
