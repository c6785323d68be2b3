"""Node processes: the executor that spins a node, the set-up and last word of a node
process (``runtime``), the zygote that forks them, ``procs`` for the tools and tests that
start them, and ``rosenv``, the loopback-only DDS environment every one runs in."""
