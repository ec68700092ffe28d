"""python -m services.learner: same options as `crar learner`."""

from services.cli import app

if __name__ == "__main__":
    app(["learner", *__import__("sys").argv[1:]])
