"""Search over the twin's states: the exact optimum by dynamic programming and the beam search
(`solver`), and the admissible lower bounds that prune and rank them (`bounds`)."""
