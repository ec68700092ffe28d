"""python -m services.api --host 127.0.0.1 --port 8000 --checkpoint PATH [--redis-url URL] [--run-id ID]"""

import typer

from services.api.cli import api

if __name__ == "__main__":
    typer.run(api)
