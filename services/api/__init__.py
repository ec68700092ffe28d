"""The crar HTTP API: ``/act`` for robots, ``/status`` and ``/checkpoints`` for operators.

``create_app(settings)`` in ``services.api.app``; run with ``crar api`` or ``python -m services.api``.
"""
