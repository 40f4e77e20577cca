"""The ``auvtune`` group, its commands' error handling, and :func:`main`."""

from __future__ import annotations

import errno
import signal
import sys
import threading

import click

from .._version import __version__
from ..errors import AuvtuneError, ValidationError
from .options import name_options
from .output import err_console
from .signals import interrupt, last_signal, stop, terminate

#: click >= 8.2 answers a group typed without a command with its help, as a UsageError
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())
#: The errors of a path itself, which the user can change.
_PATH_ERRNOS = {
    errno.ENOENT,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.ENAMETOOLONG,
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.EEXIST,
    errno.ELOOP,
}


class AuvtuneCommand(click.Command):
    """A command whose library refusals name the options the user typed, and which answers
    an interrupt with one line (click's own answer is a blank line and "aborted")."""

    def parse_args(self, ctx, args):
        ctx.meta["auvtune.args"] = list(args)  # as typed: the order of the arguments
        return super().parse_args(ctx, args)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ValidationError as exc:
            named = name_options(exc, ctx)
            if named is exc:
                raise
            raise named from None
        except KeyboardInterrupt as exc:
            stop(exc)


class AuvtuneGroup(click.Group):
    command_class = AuvtuneCommand
    group_class = type  # subgroups are AuvtuneGroup too


@click.group(cls=AuvtuneGroup)
@click.version_option(__version__, prog_name="auvtune")
def cli():
    """auvtune: model, tune and check the motion controllers of a small AUV."""


def main(argv=None, *, program: bool = False) -> None:
    """Entry point: run the CLI, turning auvtune errors into one line and exit code 2, and
    an interrupt (Ctrl-C, or SIGTERM, handled alike) into one line and exit code 130 or 143.

    ``program``: the process exits when this returns (the ``auvtune`` command), so the
    signal handlers stay; otherwise the caller's are put back."""
    # a signal handler can be installed from the main thread only
    here = threading.current_thread() is threading.main_thread()
    previous = {}
    last_signal.clear()
    if here:
        previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, terminate)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, interrupt)
    try:
        cli.main(args=argv, prog_name="auvtune", standalone_mode=False)
    except click.exceptions.Abort as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt):  # while click read the options
            stop(exc.__cause__)
        err_console.print("aborted")
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.UsageError as exc:  # an unknown option, a value not of its type or choices
        if isinstance(exc, _NO_ARGS_IS_HELP):  # a group typed alone: its help, as click shows it
            exc.show()
            sys.exit(exc.exit_code)
        cmd = exc.ctx.command_path if exc.ctx is not None else "auvtune"
        text = exc.format_message().strip().replace("\n", " ")
        click.echo(f"error: {text} (see '{cmd} --help')", err=True)
        sys.exit(2)
    except click.ClickException as exc:
        exc.show()
        sys.exit(2 if exc.exit_code == 2 else exc.exit_code)
    except AuvtuneError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:
        # a path the system refuses (a folder that cannot be made, a name too long): the
        # user's to change; any other OSError (a full disk, a closed connection) is raised
        if exc.filename is None or exc.errno not in _PATH_ERRNOS:
            raise
        reason = (exc.strerror or type(exc).__name__).lower()
        click.echo(
            f"error: path = '{exc.filename}': expected a file or folder this system can open "
            f"({reason})",
            err=True,
        )
        sys.exit(2)
    except KeyboardInterrupt as exc:
        stop(exc)
    finally:
        if not program:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        elif last_signal and here:
            # the program exits next, on the first signal's code: Python's finalisation
            # puts a handled signal back to its default, which would end the process by the
            # signal that follows (-15, not 143); an ignored one stays ignored
            for signum in previous:
                signal.signal(signum, signal.SIG_IGN)
