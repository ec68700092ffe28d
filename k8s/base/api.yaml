apiVersion: apps/v1
kind: Deployment
metadata:
  name: api
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: api
  template:
    metadata:
      labels:
        app.kubernetes.io/name: api
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: api
          image: crar
          command: ["crar", "api", "--host", "0.0.0.0", "--port", "8000"]
          envFrom:
            - configMapRef:
                name: crar-config
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef: {name: crar-secrets, key: redis-password}
            - name: CRAR_REDIS_URL
              value: redis://:$(REDIS_PASSWORD)@redis:6379/0
            - name: CRAR_API_TOKEN
              valueFrom:
                secretKeyRef: {name: crar-secrets, key: api-token}
          ports:
            - containerPort: 8000
              name: http
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - name: checkpoints
              mountPath: /data
              readOnly: true
      volumes:
        - name: checkpoints
          persistentVolumeClaim:
            claimName: checkpoints
            readOnly: true
---
apiVersion: v1
kind: Service
metadata:
  name: api
spec:
  selector:
    app.kubernetes.io/name: api
  ports:
    - name: http
      port: 80
      targetPort: http
