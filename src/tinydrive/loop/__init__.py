"""The closed loop: the student in the world, with the expert labelling what it sees."""
