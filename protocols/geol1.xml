<?xml version="1.0"?>
<!--
  geol1 MAVLink 2 dialect: what common.xml cannot carry for the geometric L1 stack
  (Kotaru, Edmonson, Sreenath, "Geometric L1 Adaptive Attitude Control for a Quadrotor UAV").
  Frames follow the paper and MAVLink: inertial NED (e3 down), body FRD; SI units.
  Message ids 53100..53109 are unused by every dialect shipped with pymavlink
  (tests/protocols/test_dialect.py checks this against all.xml and each dialect file).
  Regenerate the Python module with `python -m geol1.protocols.generate` (a test compares).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="GEOL1_CONTROLLER">
      <description>Attitude controller running onboard.</description>
      <entry value="0" name="GEOL1_CONTROLLER_PD"><description>Geometric PD (eq:controlMoment without L1).</description></entry>
      <entry value="1" name="GEOL1_CONTROLLER_PID"><description>Geometric PID (Goodarzi).</description></entry>
      <entry value="2" name="GEOL1_CONTROLLER_L1"><description>Geometric L1 adaptive (eq:controlMomentMhat).</description></entry>
      <entry value="3" name="GEOL1_CONTROLLER_EULER_L1"><description>Euler-angle L1 baseline.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="53100" name="GEOL1_THRUST_SETPOINT">
      <description>Ground position loop to onboard attitude loop: thrust vector F (eq:thrust_vector) and yaw, with the desired angular velocity and acceleration feed-forward of the attitude reference (R_d, Omega_d, dOmega_d). SET_ATTITUDE_TARGET has no slot for dOmega_d.</description>
      <field type="uint64_t" name="time_usec" units="us">Time the setpoint was computed (sender's clock).</field>
      <field type="uint32_t" name="seq">Setpoint sequence number, increments by one per setpoint.</field>
      <field type="float[3]" name="F" units="N">Thrust vector in the inertial NED frame, F = -f R e3 (eq:thrust_vector).</field>
      <field type="float" name="psi" units="rad">Desired yaw (b1d = [cos psi, sin psi, 0]).</field>
      <field type="float[3]" name="Omega_d" units="rad/s">Desired body angular velocity, Omega_d^ = R_d^T dR_d/dt.</field>
      <field type="float[3]" name="dOmega_d" units="rad/s/s">Desired body angular acceleration.</field>
      <field type="float[4]" name="q_d">R_d as quaternion (w, x, y, z), body FRD to NED.</field>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
    </message>
    <message id="53101" name="GEOL1_L1_TELEMETRY">
      <description>Onboard attitude controller telemetry: the signals of the paper's figures (true model vs reference model vs desired).</description>
      <field type="uint64_t" name="time_usec" units="us">Controller time.</field>
      <field type="float[3]" name="theta_hat" units="N.m">Uncertainty estimate theta_hat (eq:adaptationLaw).</field>
      <field type="float[3]" name="theta_f" units="N.m">Filtered estimate C(s) theta_hat.</field>
      <field type="float" name="Psi">Attitude error function Psi(R, R_d) (true vs desired).</field>
      <field type="float" name="Psi_hat">Psi(R_hat, R_d) (reference vs desired).</field>
      <field type="float" name="Psi_tilde">Psi(R, R_hat) (true vs reference).</field>
      <field type="float[3]" name="e_R">Attitude error e_R (true vs desired).</field>
      <field type="float[3]" name="e_Omega" units="rad/s">Angular velocity error e_Omega (true vs desired).</field>
      <field type="float[3]" name="e_R_tilde">Attitude error true vs reference.</field>
      <field type="float[3]" name="e_Omega_tilde" units="rad/s">Angular velocity error true vs reference.</field>
      <field type="float" name="e_Omega_norm" units="rad/s">|e_Omega|.</field>
      <field type="float" name="e_Omega_hat_norm" units="rad/s">|e_Omega_hat| (reference vs desired).</field>
      <field type="float" name="e_Omega_tilde_norm" units="rad/s">|e_Omega_tilde|.</field>
      <field type="float[4]" name="q_hat">Reference-model attitude R_hat as quaternion (w, x, y, z).</field>
      <field type="float[3]" name="Omega_hat" units="rad/s">Reference-model angular velocity Omega_hat.</field>
      <field type="float[4]" name="q_d">Desired attitude R_d as quaternion (w, x, y, z).</field>
      <field type="float[3]" name="M" units="N.m">Commanded moment M (body).</field>
      <field type="float" name="f" units="N">Commanded thrust magnitude f.</field>
      <field type="uint8_t" name="controller" enum="GEOL1_CONTROLLER">Controller in use.</field>
    </message>
    <message id="53102" name="GEOL1_LOOP_TIMING">
      <description>Loop period and execution-time statistics over the last reporting window.</description>
      <field type="uint64_t" name="time_usec" units="us">End of the window.</field>
      <field type="char[16]" name="process">Process name (onboard, ground, plant).</field>
      <field type="float" name="rate_hz" units="Hz">Nominal loop rate.</field>
      <field type="uint32_t" name="ticks">Ticks since start.</field>
      <field type="uint32_t" name="deadline_misses">Ticks since start whose execution exceeded the period.</field>
      <field type="float" name="period_p50_us" units="us">Median tick period.</field>
      <field type="float" name="period_p99_us" units="us">99th percentile tick period.</field>
      <field type="float" name="exec_p50_us" units="us">Median execution time.</field>
      <field type="float" name="exec_p99_us" units="us">99th percentile execution time.</field>
      <field type="float" name="exec_max_us" units="us">Maximum execution time.</field>
    </message>
    <message id="53103" name="GEOL1_LINK_STATS">
      <description>Receive-side statistics of one link (one subscribed key), counted since start.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the report.</field>
      <field type="char[48]" name="link">Subscribed key expression.</field>
      <field type="uint32_t" name="delivered">Frames delivered to the application.</field>
      <field type="uint32_t" name="dropped">Frames dropped by the (emulated) link or by latest-value overwrite.</field>
      <field type="uint32_t" name="malformed">Frames that failed framing, length, CRC or id checks.</field>
      <field type="uint32_t" name="rejected">Frames rejected by signing (unsigned, bad signature, replayed).</field>
      <field type="uint32_t" name="invalid">Frames with NaN/Inf or out-of-range field values.</field>
      <field type="float" name="delay_p50_us" units="us">Median publish-to-delivery delay.</field>
      <field type="float" name="delay_p99_us" units="us">99th percentile publish-to-delivery delay.</field>
      <field type="float" name="delay_max_us" units="us">Maximum publish-to-delivery delay.</field>
    </message>
    <message id="53104" name="GEOL1_PLANT_TRUTH">
      <description>Simulated plant only: the disturbance the attitude L1 estimates, for logs and the dashboard's theta vs theta_hat plot. A real vehicle has no such message.</description>
      <field type="uint64_t" name="time_usec" units="us">Plant (sim) time.</field>
      <field type="float[3]" name="theta_e" units="N.m">External moment on the body, theta_e = theta_t + m_a g (r_a x R^T e3) (eq:theta_e_sim), body FRD.</field>
      <field type="float[3]" name="theta_t" units="N.m">Its time-varying part theta_t (the scenario's disturbance), body FRD.</field>
    </message>
  </messages>
</mavlink>
