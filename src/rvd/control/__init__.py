"""The paper's controller: RBF network, switching function, adaptive backstepping law."""
