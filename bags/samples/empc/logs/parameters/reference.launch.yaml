/**:
  ros__parameters: {}
/reference:
  ros__parameters: {}
