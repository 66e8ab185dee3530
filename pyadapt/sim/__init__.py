"""The plant side: the closed-loop simulator, the Carleton lab twin (a plant with drive and
sensor effects), sensor models, payload changes and the divergence rules."""
