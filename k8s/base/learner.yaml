apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: checkpoints
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  replicas: 1  # exactly one learner owns the optimisers
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: learner
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: crar
          command: ["crar", "learner"]
          envFrom:
            - configMapRef:
                name: crar-config
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef: {name: crar-secrets, key: redis-password}
            - name: CRAR_REDIS_URL
              value: redis://:$(REDIS_PASSWORD)@redis:6379/0
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - name: checkpoints
              mountPath: /data
      volumes:
        - name: checkpoints
          persistentVolumeClaim:
            claimName: checkpoints
