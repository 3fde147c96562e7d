"""The simulation: one mission in one process, the world and robot processes of a distributed one, and the scoring
and reports both share. It assembles the boxes (firmware_emu, phone_app, world) through the links of bridge/."""
