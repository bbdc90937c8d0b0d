"""Plant model: state ordering, parameters, ball and robot dynamics, combined plant."""

