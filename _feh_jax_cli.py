"""The `feh-jax` console script: the command's own settings for its process, then
[`feh_jax.cli.main`][].

equinox reads `EQX_ON_ERROR` once, when it is imported (its documented switch), and JAX
keeps every program that holds a host callback out of its persistent cache. Under the
default (`raise`) each equinox runtime check, diffrax's checks of the saved times among
them, is a host callback, so every `feh-jax` process would trace and compile its solves
again. The CLI checks its inputs and results in Python, so it runs with
`EQX_ON_ERROR=nan` unless the environment says otherwise. It has to be set before
anything imports equinox, and importing `feh_jax.cli` imports the `feh_jax` package (and
equinox) first: hence this module outside the package.
"""

import os


def main():
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    from feh_jax.cli import main as cli

    return cli()


if __name__ == "__main__":  # pragma: no cover
    main()
