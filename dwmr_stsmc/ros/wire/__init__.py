"""On the wire: ``adapters`` (messages <-> core types), ``tick`` (the messages of every tick
as CDR bytes, read in place and built from ``patched`` templates) and ``qos`` (every
topic's QoS, in one place)."""
