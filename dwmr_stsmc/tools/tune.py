"""``dwmr tune`` (placeholder while it is written)."""


def add_arguments(parser):
    pass


def run(args):
    return 0
