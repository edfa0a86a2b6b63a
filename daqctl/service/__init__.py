"""The control service's core: one scheduler owning the DAQ, a durable journal, tokens, live events.

Layering (layers only point down): ``api`` → ``daqctl.service`` → ``daqctl.control.controller`` /
``daqctl.backends``. Nothing here imports the web framework, so the scheduler
and the journal are tested and reused without HTTP.
"""
