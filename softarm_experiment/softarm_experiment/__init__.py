"""The paper's batch experiment on the simulated arm (softarm-experiment)."""
