; hopper_ref_read_state -- the state file both drivers read (hopper's own code):
; int32 n, then float64 x[n], y[n], vx[n], vy[n], R[n] (little-endian).
; Returns the reference code's bub array [x, y, vx, vy, R, 1/R, time = 0, id] (8, n).
function hopper_ref_read_state, infile
  compile_opt idl2
  openr, lun, infile, /get_lun
  n = 0L
  readu, lun, n
  state = dblarr(n, 5)
  readu, lun, state
  free_lun, lun
  bub = dblarr(8, n)
  for k = 0, 4 do bub[k, *] = state[*, k]
  bub[5, *] = 1.0d / bub[4, *]
  bub[7, *] = dindgen(n)
  return, bub
end
