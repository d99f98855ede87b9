"""Learning: demonstrations and their teachers, training, DAgger (the flagship), model cards, Minari."""
