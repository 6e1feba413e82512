"""The session service: lifecycle transitions, the control lease and the audit trail.

``audit`` writes events; ``lifecycle`` holds the database side of every transition (created →
running → stopped, completed or interrupted) and of the lease; ``service`` is what the routers
call: it takes the lease, drives the supervisor and audits, with every write on the lifecycle
database thread. Modules import nothing of this package's ``__init__``, so ``server.recording``
can use ``audit`` while ``service`` uses the supervisor, which uses the recorder.
"""
