"""``python -m cadgrasp ...``: the ``cadgrasp`` command, also as torchrun starts it.

torchrun --nproc_per_node 2 -m cadgrasp train wrist DATA --preset ci --out RUN
"""

from cadgrasp.cli.main import entrypoint

if __name__ == "__main__":
    entrypoint()
