"""Data plane: wire codec, replay and weight store, in memory and over Redis.

The Redis adapters import `redis` only here; nothing else in crar_common needs it.
"""
