# The router in front of the replicas: /pods/<replica>/... goes to that replica (the URLs a
# session is created with), everything else to the Service of ready replicas (new sessions,
# avatars, the page). nginx, because a Kubernetes Service cannot address one pod of many.
apiVersion: v1
kind: ConfigMap
metadata:
  name: avatar-router
  namespace: avatar
data:
  nginx.conf: |
    worker_processes auto;
    pid /tmp/nginx.pid;
    events { worker_connections 4096; }
    http {
        client_body_temp_path /tmp/body;
        proxy_temp_path /tmp/proxy;
        client_header_timeout 10s;
        client_body_timeout 10s;
        client_max_body_size 256k;
        server_tokens off;
        access_log off;
        resolver kube-dns.kube-system.svc.cluster.local valid=10s ipv6=off;
        map $http_upgrade $connection_upgrade { default upgrade; '' close; }
        server {
            listen 8080;
            proxy_http_version 1.1;
            proxy_set_header Host $http_host;
            proxy_set_header X-Forwarded-For $proxy_add_x_forwarded_for;
            proxy_set_header X-Forwarded-Proto $http_x_forwarded_proto;
            proxy_set_header Upgrade $http_upgrade;
            proxy_set_header Connection $connection_upgrade;
            proxy_buffering off;
            proxy_read_timeout 3600s;
            location ~ ^/pods/(?<pod>avatar-[0-9]+)/(?<rest>.*)$ {
                proxy_pass http://$pod.avatar-pods.avatar.svc.cluster.local:8000/$rest$is_args$args;
            }
            location / {
                proxy_pass http://avatar.avatar.svc.cluster.local:8000;
            }
        }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: avatar-router
  namespace: avatar
spec:
  replicas: 2
  selector:
    matchLabels: {app: avatar-router}
  template:
    metadata:
      labels: {app: avatar-router}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 101}
      containers:
        - name: nginx
          image: nginx:1.27-alpine
          ports:
            - {name: http, containerPort: 8080}
          readinessProbe:
            tcpSocket: {port: http}
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {cpu: "1", memory: 256Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
          volumeMounts:
            - {name: conf, mountPath: /etc/nginx/nginx.conf, subPath: nginx.conf}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: conf
          configMap: {name: avatar-router}
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: avatar-router
  namespace: avatar
spec:
  selector: {app: avatar-router}
  ports:
    - {name: http, port: 80, targetPort: http}
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: avatar
  namespace: avatar
  annotations:
    # ingress-nginx: WebSocket streams last; bodies as small as the server's limit
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-body-size: 256k
    nginx.ingress.kubernetes.io/proxy-buffering: "off"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [avatars.example.com]
      secretName: avatars-tls
  rules:
    - host: avatars.example.com
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service: {name: avatar-router, port: {name: http}}
