"""python -m services.actor [--actor-id N ...]: same options as `crar actor`."""

from services.cli import app

if __name__ == "__main__":
    app(["actor", *__import__("sys").argv[1:]])
