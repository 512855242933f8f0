"""``servoplan serve``: the HTTP planning service (uvicorn) and, if available, the 3-D viewer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "serve"
HELP = "start the HTTP planning service (and the viewer)"
EPILOG = """examples:
  servoplan serve                                  http://127.0.0.1:8000 (docs at /docs), viewer at /viewer/
  servoplan serve --port 9000 --no-viewer --workers 4
  servoplan serve --host 0.0.0.0 --data-dir /data  inside a container
  SERVOPLAN_API_KEY=... servoplan serve            every route but /health needs 'Authorization: Bearer ...'
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``servoplan serve`` (each overrides the matching ``SERVOPLAN_*`` variable)."""
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1; SERVOPLAN_HOST)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default 8000; SERVOPLAN_PORT)")
    parser.add_argument("--no-viewer", action="store_true", help="do not start the viewer")
    parser.add_argument("--viewer-port", type=int, default=None, help="viewer port (default 8080)")
    parser.add_argument("--data-dir", type=Path, default=None, help="SQLite folder (default ~/.local/share/servoplan)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default 2)")


def run(args: argparse.Namespace) -> int:
    """Build the settings, print the URLs on stderr, run uvicorn until interrupted."""
    import uvicorn
    from pydantic import ValidationError

    from servoplan.contract.errors import InvalidRequest
    from servoplan.robot.validation import field_path
    from servoplan.service.app import create_app
    from servoplan.service.logging import configure_logging
    from servoplan.service.settings import Settings

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "viewer_port": args.viewer_port,
                                   "data_dir": args.data_dir, "workers": args.workers}.items() if v is not None}
    overrides["viewer"] = not args.no_viewer
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise InvalidRequest(err["msg"], field=field_path(tuple(err["loc"]))) from None
    configure_logging(settings.log_level)
    app = create_app(settings)
    shown = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    sys.stderr.write(f"servoplan service: http://{shown}:{settings.port}  (API docs: http://{shown}:{settings.port}/docs)\n")
    if settings.viewer:
        door = "; behind the API key: open /viewer/?key=<key> once" if settings.api_key is not None else ""
        from servoplan.service.routers.viewer import viewer_host

        sys.stderr.write(f"servoplan viewer:  http://{shown}:{settings.port}/viewer/  (viser itself on "
                         f"{viewer_host(settings)}:{settings.viewer_port}{door})\n")
    sys.stderr.write(f"data: {_redacted(str(settings.store_target))}\n")
    if settings.queue_url:
        sys.stderr.write(f"queue: {_redacted(settings.queue_url)} (jobs run on `servoplan worker` processes)\n")
    sys.stderr.flush()
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_config=None, access_log=False,
                            lifespan="on", timeout_graceful_shutdown=5)
    uvicorn.Server(config).run()
    return 0


def _redacted(url: str) -> str:
    """``url`` with any password replaced by ``***`` (the store or queue URL printed at start-up)."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return urlunsplit(parts._replace(netloc=netloc))
