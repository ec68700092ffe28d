apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: actor
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      terminationGracePeriodSeconds: 30  # SIGTERM: the actor flushes its transitions and exits 0
      containers:
        - name: actor
          image: crar
          command: ["crar", "actor"]  # no CRAR_ACTOR_ID: each replica takes a fresh id from Redis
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
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "1", memory: 2Gi}
