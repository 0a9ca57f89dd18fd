"""Control maths: configuration, designs and their checks, controllers, estimators, the tick, safety."""
