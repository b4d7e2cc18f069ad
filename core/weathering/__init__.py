"""The weathering operators: the paper's stochastic opening, Jones et al.'s tafoni, and what directs them."""
