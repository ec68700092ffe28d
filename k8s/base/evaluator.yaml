apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
spec:
  replicas: 1  # one validation per eval_every fleet episodes; more replicas would repeat it
  strategy:
    type: Recreate  # not two evaluators during a rollout
  selector:
    matchLabels:
      app.kubernetes.io/name: evaluator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: evaluator
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      terminationGracePeriodSeconds: 30
      containers:
        - name: evaluator
          image: crar
          command: ["crar", "evaluator"]  # eval records in the learner's metrics.jsonl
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
