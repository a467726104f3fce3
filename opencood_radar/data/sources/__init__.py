"""Sources (HEAL: dataset = fusion strategy x source): how each dataset's frames and labels are read --
:mod:`.opv2v_r` (OPV2V-style folders), :mod:`.v2x_r` (camera-0 field-of-view crop), :mod:`.adver_city`
(object classes), :mod:`.truckscenes` (MAN TruckScenes, with its split selection in :mod:`.truckscenes_split`)."""
