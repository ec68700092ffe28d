"""crar services: thin processes around crar_common."""
