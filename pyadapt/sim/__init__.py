"""The plant side: the closed-loop simulator and its plant interface (plant: RigidPlant, the
default; the Carleton lab twin, a plant with drive and sensor effects, runs through the same
loop), sensor models, payload changes and the divergence rules."""
