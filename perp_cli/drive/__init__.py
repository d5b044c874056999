"""A person at the wheel (``perp drive``, design §12): the advised car driven in a browser,
the advice of a chosen policy shown as a number, and the drive recorded as data.

- ``advice``: the advisor (none, OSL, PCP, PeRP with its DTI) on the person's car;
- ``session``: the SUMO episode stepped in real time, the keys, the rows; and ``simulate``,
  the same episode with a simulated driver;
- ``recording``: the pending drive on disk (whole part files, a lock) and its publishing
  as a ``drive`` artifact, also of a drive a killed server left;
- ``server``: the page (``page.html``) and its WebSocket, one car per server.

The stage that ties them is ``perp_cli.stages.drive``; nothing here reads the CLI.
"""
