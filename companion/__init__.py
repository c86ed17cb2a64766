"""The offboard flight-controller companion: the paper's adaptive neural controller and its shells."""
