// The camera pose shared by the study's trial viewer and the web app's viewer, which both keep
// several orbit views of one room looking from the same place.

// Give `view` the pose of `source` (each `{camera, controls}`: a PerspectiveCamera and its
// OrbitControls): position, orientation, zoom and orbit target. The aspect ratio stays the view's
// own, since side-by-side and stacked canvases differ in shape.
export function copyCameraPose(view, source) {
  view.camera.position.copy(source.camera.position);
  view.camera.quaternion.copy(source.camera.quaternion);
  view.camera.zoom = source.camera.zoom;
  view.camera.updateProjectionMatrix();
  view.controls.target.copy(source.controls.target);
  view.controls.update();
}
