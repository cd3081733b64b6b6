"""The command line's side of the output folders ([`RunFolder`][]): the `--out` and
`--overwrite` options, the check before the work, and one-line errors for a write that
fails after it (a full disk)."""

from __future__ import annotations

import errno

import click

from ._run_folder import RunFolder, input_files

__all__ = ["Group", "not_fitted", "out_dir_option", "outputs"]


def out_dir_option(f):
    """`--out DIR` (required) and `--overwrite`, for a command that writes a folder."""
    f = click.option(
        "--overwrite",
        is_flag=True,
        help="Replace an earlier run's files in --out (those its run.json lists).",
    )(f)
    return click.option(
        "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder."
    )(f)


def not_fitted(folder: RunFolder, path, result, msgs, why: str):
    """A run that produced no valid model: write its result (the record of why) to `path`
    with the warnings `msgs`, close the run folder, and fail with `why` (a non-zero exit;
    no params.json that would pass for a fit)."""
    from ._jsonio import write_json

    write_json(path, result.to_dict() | {"warnings": list(msgs)})
    folder.finish()
    raise click.ClickException(why)


def outputs(out, overwrite=False, file=False, **inputs) -> RunFolder:
    """The output place of the running command, checked before any work: created, written to
    and refused when another run's files are there (without `overwrite`). `inputs`:
    `params`, `table`, `campaign` paths (None for the embedded ones).

    **Raises:** `click.ClickException`, one line naming the place and the remedy."""
    ctx = click.get_current_context()
    try:
        return RunFolder.open(
            out,
            ctx.info_name,
            inputs=input_files(**inputs),
            options=ctx.params,
            overwrite=overwrite,
            file=file,
        )
    except (OSError, ValueError) as e:
        raise click.ClickException(str(e)) from None


class Group(click.Group):
    """A click group whose commands' file-system errors (a disk filled during the writes,
    an input unreadable) end in one `error:` line, not a traceback. A broken pipe is left
    to click, which handles it."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except OSError as e:
            if e.errno == errno.EPIPE:
                raise
            where = f": {e.filename}" if e.filename else ""
            raise click.ClickException(f"{e.strerror or e}{where}") from None
