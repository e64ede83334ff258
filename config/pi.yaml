# PI launch controller (paper section 4, Fig. 7): strategy 'pi'.
#   clutch_ros sim --controller pi --params-file config/pi.yaml
# The values are the defaults of clutch_ros.control.pi.PiParams. They were
# tuned once on the reduced plant (clutch_ros sim, 3 s launches, default
# S-curve reference to 1000 Nm, launch speed 1925 rpm from pedal 0.85, engine
# starting at 2000 rpm) over the friction range mu = 0.1, 0.2, 0.5 around the
# nominal 0.2 the actuator assumes. Figures quoted below are measured on those
# launches, one parameter changed from the tuned set at a time.
/**:
  ros__parameters:
    strategy: pi
    # Engine-speed loop crossover Kp / J_e = 1.84 / 0.184 = 10 rad/s at the
    # nominal mu. The loop gain scales with mu / mu_nominal, so at mu = 0.5 the
    # crossover is 25 rad/s, half the clutch actuator bandwidth (1 / 0.02 s).
    # Kp = 3.7 raised the peak jerk at mu = 0.5 from 11.7 to 17.3 m/s^3;
    # Kp = 0.9 let the engine sag to 1818 rpm at mu = 0.5 (1842 tuned).
    pi_speed_kp: 1.84
    # Integral zero Ki / Kp = 5.4 rad/s: removes the torque-map error of a
    # wrong mu within a few tenths of a second. Ki = 5 let the engine sag to
    # 1804 rpm at mu = 0.5 and flare to 2121 rpm at mu = 0.1 (2068 tuned);
    # Ki = 20 raised the peak jerk to 12.5 m/s^3 without a faster lock-up.
    pi_speed_ki: 10.0
    # 50 rad/s^2 (480 rpm/s): the engine starts at 2000 rpm, above the launch
    # speed; stepping the target at once makes the P term grab the clutch at
    # the start: 19.0 m/s^3 of jerk at mu = 0.2 and 45.4 at mu = 0.5. With the
    # slew the peak jerk is that of the lock-up, 11.2 to 11.7 m/s^3.
    pi_launch_speed_slew: 50.0
    # Decoupling feedforward of the measured engine torque (Serrarens et al.
    # 2004). Without it the clutch lags the rising engine torque: the engine
    # flares to 2075 rpm before lock-up at mu = 0.2 (1939 tuned) and the clutch
    # dissipates 10.1 kJ instead of 9.7 kJ.
    pi_torque_feedforward: 1.0
