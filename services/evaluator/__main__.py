"""python -m services.evaluator [--eval-every N ...]: same options as `crar evaluator`."""

from services.cli import app

if __name__ == "__main__":
    app(["evaluator", *__import__("sys").argv[1:]])
