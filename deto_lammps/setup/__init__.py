"""From a case file to a design problem: the schema, selectors, the model of a load case, the problem."""
