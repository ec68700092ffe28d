"""crar: CRAR risk-aware mapless navigation - the method, simulator and training loops.

Free of service concerns (no Redis, FastAPI or Ray imports here).
"""

__version__ = "0.1.0"
