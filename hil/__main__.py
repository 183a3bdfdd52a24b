import sys


def main() -> int:
    """``python -m hil`` and the ``hil`` script: start-up pruned, then the command line."""
    from hil.startup import prune

    prune(sys.argv[1:])
    from hil.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
