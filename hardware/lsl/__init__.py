"""Lab Streaming Layer (docs/lsl.md), optional: the loop's signals out on the lab's clock, a lab's moment in.

Off by default and never required: ``EXOSTRIDE_LSL=1`` (or ``exostride serve/demo --lsl``) turns it on
in the loop process; ``EXOSTRIDE_LSL_MOMENT`` names the lab's moment stream (default: the first stream
of type ``Moment``). Without ``pylsl`` installed (the ``lsl`` extra) it logs and stays off.
"""
