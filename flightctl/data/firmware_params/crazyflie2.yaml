params:
  pid_attitude.roll_kp:
    default_value: 6.0
    is_stored: true
    stored_value: 6.0
  pid_attitude.pitch_kp:
    default_value: 6.0
    is_stored: true
    stored_value: 6.0
  pid_rate.roll_kp:
    default_value: 250.0
    is_stored: true
    stored_value: 250.0
  pid_rate.pitch_kp:
    default_value: 250.0
    is_stored: true
    stored_value: 250.0
  supervisor.tmblChckEn:
    default_value: 1
    is_stored: true
    stored_value: 1
type: persistent_param_state
version: '1'
