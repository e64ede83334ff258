# Held-out scenarios for the comparison of the tuned strategies (bench/tuned.py). None of them is in the
# tuning set (clutch_ros.analysis.tune.DEFAULT_SCENARIOS); they include its corners: the heavy car
# (+20 %, 1374 kg), the steepest grade (8 %, 0.0798 rad), the lowest and highest true friction (0.15, 0.4;
# the controllers assume 0.2), pedal 0.3-1.0, initial engine speed 1650-2300 rpm, both plant models.
# Keys as the 'clutch_ros sweep' axes: mu, mass (kg), grade (rad), pedal, engine_rpm, plant.
name: held_out
duration: 4.0
scenarios:
  - {mu: 0.15, mass: 1374.0, grade: 0.0798299857, pedal: 1.0}
  - {mu: 0.15, mass: 1374.0, grade: 0.0798299857, pedal: 1.0, plant: extended}
  - {mu: 0.4, mass: 1374.0, grade: 0.0798299857, pedal: 0.6}
  - {mu: 0.4, mass: 916.0, pedal: 0.3}
  - {mu: 0.15, pedal: 0.85}
  - {mu: 0.4, mass: 1374.0, pedal: 1.0, plant: extended}
  - {mu: 0.2, mass: 1374.0, pedal: 0.45, engine_rpm: 1700.0}
  - {mu: 0.3, mass: 1030.5, grade: 0.0199973, pedal: 0.75, engine_rpm: 2300.0, plant: extended}
  - {mu: 0.25, grade: 0.0599282, pedal: 0.9, engine_rpm: 1900.0}
  - {mu: 0.18, mass: 1316.75, grade: 0.0798299857, pedal: 0.5}
  - {mu: 0.22, mass: 973.25, grade: 0.0299910, pedal: 0.35, engine_rpm: 1650.0}
  - {mu: 0.15, mass: 916.0, grade: 0.0798299857, pedal: 0.7, plant: extended}
