apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: crar
labels:
  - pairs:
      app.kubernetes.io/part-of: crar
    includeSelectors: false
resources:
  - namespace.yaml
  - configmap.yaml
  - redis.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
  - api.yaml
secretGenerator:
  # replace these literals in an overlay (or use an external secret store) before deploying
  - name: crar-secrets
    literals:
      - redis-password=change-me
      - api-token=change-me
generatorOptions:
  disableNameSuffixHash: true
images:
  - name: crar
    newName: crar
    newTag: latest
