# KubeRay RayJob: runs the scale-out entrypoint on a Ray cluster it creates (needs the KubeRay operator).
# kubectl apply -n crar -f k8s/ray/rayjob.yaml   (after the base: it uses its Redis and Secret)
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: crar-scale-out
  namespace: crar
spec:
  entrypoint: python -m services.ray_job --actors 16 --duration 3600
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    env_vars:
      CRAR_RUN_ID: ray
      CRAR_VARIANT: crar
      CRAR_CHECKPOINT_DIR: /data/checkpoints
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "127.0.0.1"  # the jobs API runs code: keep it off the network
        port: "6380"  # not 6379: that is Redis's port
      template:
        spec:
          containers:
            - name: ray-head
              image: crar-ray:latest  # the crar image plus `pip install 'ray[default]'`
              env:
                - name: REDIS_PASSWORD
                  valueFrom:
                    secretKeyRef: {name: crar-secrets, key: redis-password}
                - name: CRAR_REDIS_URL
                  value: redis://:$(REDIS_PASSWORD)@redis:6379/0
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "4", memory: 16Gi}
    workerGroupSpecs:
      - groupName: actors
        replicas: 4
        minReplicas: 1
        maxReplicas: 8
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: crar-ray:latest
                env:
                  - name: REDIS_PASSWORD
                    valueFrom:
                      secretKeyRef: {name: crar-secrets, key: redis-password}
                  - name: CRAR_REDIS_URL
                    value: redis://:$(REDIS_PASSWORD)@redis:6379/0
                resources:
                  requests: {cpu: "4", memory: 4Gi}
                  limits: {cpu: "4", memory: 8Gi}
