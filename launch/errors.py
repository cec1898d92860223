"""Errors the CLI turns into exit codes (kept apart from cli.py, which also runs as __main__)."""


class UsageError(Exception):
    """Bad input a person must fix; printed without a traceback, exit code 2."""


class SessionError(Exception):
    """No Zenoh session could be opened (e.g. no router reachable): one line, exit code 1."""


def open_cli_session(mode: str, **kwargs: object):  # noqa: ANN201 - zenoh.Session
    """``middleware.session.open_session`` for a CLI verb: a bad config (missing file, not
    JSON5, unknown key) raises UsageError, a session that cannot open SessionError."""
    from zfleet.middleware.session import open_session

    try:
        return open_session(mode, **kwargs)  # type: ignore[arg-type]
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    except Exception as exc:  # zenoh.ZError
        raise SessionError(f"cannot open a zenoh session ({exc})") from None
