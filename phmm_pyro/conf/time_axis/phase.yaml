name: phase
