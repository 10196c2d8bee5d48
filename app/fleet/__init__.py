"""Fleet operations: a Zenoh router with TLS and access control (``uvd router``), its
certificates and configs (``uvd fleet certs``), the web dashboard (``uvd dashboard``), light
status publishers (``uvd fleet-sim``) and their benchmark (``uvd bench fleet``); the robot's
side of it (history, report and abort queryables) is :mod:`app.fleet.robot`."""
