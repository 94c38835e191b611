"""A stand-in extra subcommand module (the contract: add_arguments + main)."""

CALLS = []


def add_arguments(parser):
    parser.add_argument("--n", type=int, default=1)


def main(args):
    CALLS.append(args.n)
    return 7
