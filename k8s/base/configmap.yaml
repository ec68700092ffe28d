apiVersion: v1
kind: ConfigMap
metadata:
  name: crar-config
data:
  CRAR_RUN_ID: default
  CRAR_VARIANT: crar
  CRAR_SEED: "0"
  CRAR_LOG_LEVEL: INFO
  CRAR_CHECKPOINT_DIR: /data/checkpoints
  CRAR_CHECKPOINT: /data/checkpoints
