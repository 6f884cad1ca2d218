<!-- fragments.template.xml: the blocks sim/fdm.py repeats for each motor of the vehicle
     config's [[motors]] table and for each skid contact, separated by marker lines. -->
<!-- @@PROPERTIES@@ -->
    <property value="0.0">fcs/rotor${N}/cmd-rad_sec</property>
    <property value="0.0">fcs/rotor${N}/speed-rad_sec</property>
    <property value="1.0">fcs/rotor${N}/efficiency</property>
<!-- @@CHANNEL@@ -->
    <channel name="rotor${N}">
      <!-- w_prev: the rotor speed at the start of this physics step -->
      <fcs_function name="fcs/rotor${N}/speed-prev-rad_sec">
        <function><property>fcs/rotor${N}/speed-rad_sec</property></function>
      </fcs_function>
      <!-- first-order lag, exact for a held command: w = w_prev + a (w_cmd - w_prev),
           a = 1 - exp(-dt / tau) = ${LAG_ALPHA} -->
      <fcs_function name="fcs/rotor${N}/speed-rad_sec">
        <function>
          <sum>
            <property>fcs/rotor${N}/speed-prev-rad_sec</property>
            <product>
              <value>${LAG_ALPHA}</value>
              <difference>
                <property>fcs/rotor${N}/cmd-rad_sec</property>
                <property>fcs/rotor${N}/speed-prev-rad_sec</property>
              </difference>
            </product>
          </sum>
        </function>
      </fcs_function>
      <!-- w^2 for thrust and torque. JSBSim runs FGPropagate first in each frame, so the
           forces computed here belong to the state at the end of this frame, when the
           rotor speed is w (not the mid-step speed). -->
      <fcs_function name="fcs/rotor${N}/speed-sq">
        <function>
          <pow>
            <property>fcs/rotor${N}/speed-rad_sec</property>
            <value>2.0</value>
          </pow>
        </function>
      </fcs_function>
    </channel>
<!-- @@REACTIONS@@ -->
    <!-- motor ${N}: thrust c_T w^2 (lbf) along body -z at the hub -->
    <force name="rotor${N}_thrust" frame="BODY">
      <function>
        <product>
          <value>${C_T_LBF_S2}</value>
          <property>fcs/rotor${N}/efficiency</property>
          <property>fcs/rotor${N}/speed-sq</property>
        </product>
      </function>
      <location unit="M"><x>${X_M}</x><y>${Y_M}</y><z>${Z_M}</z></location>
      <direction><x>0</x><y>0</y><z>-1</z></direction>
    </force>
    <!-- motor ${N}: reaction torque c_Q w^2 (lbf*ft), spin ${SPIN} seen from above -->
    <moment name="rotor${N}_torque" frame="BODY">
      <function>
        <product>
          <value>${C_Q_LBFFT_S2}</value>
          <property>fcs/rotor${N}/efficiency</property>
          <property>fcs/rotor${N}/speed-sq</property>
        </product>
      </function>
      <direction><x>0</x><y>0</y><z>${TORQUE_DIR_Z}</z></direction>
    </moment>
<!-- @@CONTACT@@ -->
    <contact name="${NAME}" type="STRUCTURE">
      <location unit="M"><x>${X_M}</x><y>${Y_M}</y><z>${Z_M}</z></location>
      <static_friction>${STATIC_FRICTION}</static_friction>
      <dynamic_friction>${DYNAMIC_FRICTION}</dynamic_friction>
      <spring_coeff unit="N/M">${SPRING_N_M}</spring_coeff>
      <damping_coeff unit="N/M/SEC">${DAMPING_N_S_M}</damping_coeff>
    </contact>
