"""``tagorder serve`` and ``tagorder token create`` (registered on the main CLI by
:func:`register`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

token_app = typer.Typer(no_args_is_help=True, help="API tokens of the service.")


def _settings(db: str | None, data_dir: Path | None, **kw):
    from tagorder.service.settings import Settings, default_data_dir

    return Settings(db_url=db, data_dir=data_dir or default_data_dir(), **kw)


def serve(
    db: Annotated[str | None, typer.Option(
        help="Database URL (postgresql+psycopg://USER@HOST:PORT/DB); default: the SQLite "
             "file DATA_DIR/tagorder.db.")] = None,
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to listen on.")] = 8000,
    data_dir: Annotated[Path | None, typer.Option(
        help="Uploaded surveys and the SQLite file (default $TAGORDER_DATA_DIR or "
             "./tagorder-data).")] = None,
    demo: Annotated[bool, typer.Option(
        help="Load the demo shelf (a simulated survey with misplaced books) and print a "
             "staff token.")] = False,
    workers: Annotated[int, typer.Option(min=0, help="Processing threads.")] = 1,
    max_upload_mb: Annotated[float, typer.Option(help="Upload size limit, MiB.")] = 200.0,
    lease_s: Annotated[float, typer.Option(
        help="A running survey not heard of for this long is taken up again.")] = 60.0,
    abandon_after_h: Annotated[float, typer.Option(
        min=0, help="A live survey with no chunk for this long is marked abandoned: it "
                    "takes no more chunks, what it was sent is kept until an admin "
                    "deletes it (0: never).")] = 24.0,
    webhook_url: Annotated[str | None, typer.Option(help="POST alerts here as JSON.")] = None,
    smtp_host: Annotated[str | None, typer.Option(help="E-mail alerts via this SMTP server.")]
    = None,
    smtp_port: Annotated[int, typer.Option(help="SMTP port.")] = 25,
    smtp_to: Annotated[list[str] | None, typer.Option(help="E-mail alerts to (repeatable).")]
    = None,
    misplaced_rate: Annotated[float, typer.Option(
        help="Prior probability that a book is misplaced, in (0, 1), for the default "
             "method's catalogue diff: an item is alerted only where P(out of place) >= "
             "0.99 given it. Lower for a tidier library.")] = 0.1,  # slots.RATE
) -> None:
    """Run the backend service: API, workers and the dashboard."""
    import uvicorn

    from tagorder.service import create_app

    try:  # Settings checks the rate
        settings = _settings(db, data_dir, workers=workers, lease_s=lease_s,
                             misplaced_rate=misplaced_rate,
                             abandon_after_s=abandon_after_h * 3600.0,
                             max_upload_bytes=int(max_upload_mb * 1024 * 1024),
                             webhook_url=webhook_url, smtp_host=smtp_host,
                             smtp_port=smtp_port, smtp_to=tuple(smtp_to or ()))
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--misplaced-rate") from exc
    if demo:
        from tagorder.service.demo import load_demo

        token = load_demo(settings)
        typer.echo(f"demo shelf loaded; staff token for the dashboard: {token}")
    typer.echo(f"dashboard: http://{host}:{port}/  API: http://{host}:{port}/docs")
    uvicorn.run(create_app(settings), host=host, port=port, log_level="info")


@token_app.command("create")
def token_create(
    scope: Annotated[str, typer.Option(help="upload, staff or admin.")],
    name: Annotated[str, typer.Option(help="Who or what the token is for.")],
    db: Annotated[str | None, typer.Option(help="Database URL (as for serve).")] = None,
    data_dir: Annotated[Path | None, typer.Option(help="As for serve.")] = None,
) -> None:
    """Create an API token; it is printed once, alone on the last line, and stored hashed."""
    from tagorder.service.auth import create_token
    from tagorder.service.db import Database, upgrade

    settings = _settings(db, data_dir)
    Path(settings.data_dir).mkdir(parents=True, exist_ok=True)
    database = Database(settings.url())
    try:
        upgrade(database.engine)
        with database.session() as session:
            token = create_token(session, name=name, scope=scope)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    finally:
        database.dispose()
    typer.echo(f"token {name!r} with scope {scope}; it is shown only now:")
    typer.echo(token)


def register(app: typer.Typer) -> None:
    """Add ``serve`` and ``token`` to the main CLI."""
    app.command("serve")(serve)
    app.add_typer(token_app, name="token")
