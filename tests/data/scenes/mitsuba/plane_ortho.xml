<scene version="3.0.0">
    <!-- an orthographic camera 60 degrees off the normal of a 1 x 1 square: wi = (0, -sin 60, cos 60) -->
    <bsdf type="diffuse" id="tile"/>
    <sensor type="orthographic">
        <transform name="to_world">
            <lookat origin="0, -4.330127, 2.5" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="64"/>
            <integer name="height" value="64"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.5"/>
        </transform>
        <ref id="tile"/>
    </shape>
</scene>
