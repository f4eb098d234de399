"""`priboot benchmark`: closed-loop driving quality on fixed, versioned, shipped route suites."""
